"""What each robot-file key means, for the generated tables of docs/concepts/robot-files.md.

The key names, their kinds, which are required, their defaults, allowed values and
range checks are read from the schema in `ctr_jax/robot_files/` when the site is built
(see `reference_tables.py`); only the meaning of a key is written here, because the
schema has no text for it. The build fails (under `--strict`) when the schema has a key
that is not described here, or when a description names a key the schema no longer
has, so the two cannot drift apart.

Tables are named as in a file: `"[rod]"`, `"[[tubes]]"`, `"[tubes.precurvature]"`;
the top level of a robot type is `"type = NAME"`.

`DEFAULTS` gives the text of a default that the schema cannot state as a constant (one
computed from the rest of the file), or of a key checked outside the schema's tables.
`KINDS` does the same for the kind of such a key.
"""

ROD = {
    "length": r"length $\ell$ (m)",
    "outer_diameter": "outer diameter (m)",
    "inner_diameter": "inner diameter (m), 0 for a solid rod",
    "youngs_modulus": "Young's modulus $E$ (Pa)",
    "shear_modulus": "shear modulus $G$ (Pa); give this or `poisson_ratio`",
    "poisson_ratio": r"Poisson's ratio $\nu$, $G = E / (2(1+\nu))$",
    "model": '`"kirchhoff"` (no shear or extension, eq. 2.16) or `"cosserat"` (eq. 2.15)',
    "weight_per_length": "own weight as a force per length, global frame (N/m)",
    "sections": "sections of the reference shape, base first (below); the rod is "
    "straight beyond the last one",
}

SECTIONS = {
    "length": "length of the section (m)",
    "curvature": "its constant curvature about the local $x$ axis (1/m)",
    "curvature_vector": "or its full $u^* = [u_x, u_y, u_z]$ (1/m)",
}

DESCRIPTIONS = {
    "[base]": {
        "position": "position of the base frame (m), global frame",
        "rotation": "rotation of the base frame, 3×3, columns the frame's axes",
        "euler_xyz": "or XYZ Euler angles (rad), $R = R_x R_y R_z$",
    },
    "[rod]": ROD,
    "[[rod.sections]]": SECTIONS,
    "[backbone]": ROD,
    "[[backbone.sections]]": SECTIONS,
    "type = rod": {
        "type": "the robot family",
        "rod": "the rod",
        "base": "the base pose; the identity when absent",
    },
    "type = concentric_tube": {
        "type": "the robot family",
        "model": '`"loaded"` (eq. 3.58: tip, point and distributed loads), '
        '`"free_space"` (the torsion model, eqs. 3.19–3.25), `"transmissional_torsion"` '
        'or `"bending_only"` (the comparison models of 3.3)',
        "tubes": "one table per tube, innermost first",
        "base": "the base pose, as for rods",
    },
    "[[tubes]]": {
        "outer_diameter": "outer diameter (m); it must fit inside the next tube's inner "
        "diameter",
        "inner_diameter": "inner diameter (m), 0 for a wire",
        "straight_length": "straight part, from the actuator (m)",
        "curved_length": "precurved part at the distal end (m)",
        "curvature": "constant precurvature about the local $x$ axis (1/m); give this or "
        "`[precurvature]`",
        "precurvature": "or a precurvature table (below)",
        "youngs_modulus": "Young's modulus $E$ (Pa)",
        "shear_modulus": "shear modulus $G$ (Pa); give this or `poisson_ratio`",
        "poisson_ratio": r"Poisson's ratio $\nu$",
    },
    "[tubes.precurvature]": {
        "kind": '`"constant"` (takes `curvature`), `"polynomial"` (`coefficients_x/_y/_z`) '
        'or `"tabulated"` (`arc_lengths`, `curvature_x/_y/_z`)',
        "curvature": "constant precurvature about the local $x$ axis (1/m)",
        "coefficients_x": r"polynomial coefficients of $u^*_x(\sigma) = \sum_k c_k \sigma^k$, "
        r"constant term first, $\sigma$ from the start of the curved part (m)",
        "coefficients_y": "the same for $u^*_y$",
        "coefficients_z": "the same for $u^*_z$",
        "arc_lengths": r"increasing $\sigma$ of the samples of a tabulated precurvature "
        "(m), at least two",
        "values": "not used: listed by the schema, refused with every `kind`",
        "curvature_x": "tabulated $u^*_x$ at `arc_lengths` (1/m); missing components are 0",
        "curvature_y": "tabulated $u^*_y$ (1/m)",
        "curvature_z": "tabulated $u^*_z$ (1/m)",
    },
    "type = tendon": {
        "type": "the robot family",
        "tendon_model": '`"coupled"` (the Cosserat rod and string model, 4.2) or '
        '`"point_moment"` (4.2.8)',
        "cross_section_radius": "largest distance of a tendon from the centroid (m), e.g. "
        "the support disks' radius",
        "backbone": "the backbone rod: the keys of `[rod]` (`model = \"cosserat\"` gives "
        'eq. 4.16, `"kirchhoff"` eq. 4.17)',
        "tendons": "one table per tendon",
        "base": "the base pose, as for rods",
    },
    "[[tendons]]": {
        "route": "how the tendon crosses the cross section: the keys each route takes "
        "are in the table below",
        "end": "arc length where the tendon is attached (m); shorter tendons make "
        "multi-section robots",
        "offset": "`straight`: the constant position `[x, y]` in the cross section (m)",
        "radius": "`helical`, `polynomial_angle`: distance from the centroid (m)",
        "turns_per_length": "`helical`: turns per metre (1/m)",
        "phase": "`helical`: angle at $s = 0$ (rad)",
        "coefficients": "`polynomial_angle`: angle(s) = c0 + c1 s + … (rad, eq. 4.28)",
        "arc_lengths": "`tabulated`: arc lengths of the samples (m), covering "
        "[0, `end`]",
        "x": "`tabulated`: $x$ at the samples (m), a natural cubic spline",
        "y": "`tabulated`: $y$ at the samples (m)",
    },
    "type = concentric_tendon": {
        "type": "the robot family",
        "tubes": "the tubes, innermost first, as for `concentric_tube`",
        "tendons": "the tendons on tube 1, as for `tendon`; `end` and the routes are "
        "measured along tube 1 from its base, and `end` defaults to tube 1's length",
        "cross_section_radius": "largest distance of a tendon from tube 1's centroid (m)",
        "base": "the base pose, as for rods",
    },
    "type = planar_tendon": {
        "type": "the robot family",
        "length": "backbone length $L$ (m)",
        "bending_stiffness": "$EI$ (N m²); or give `diameter` and `youngs_modulus`",
        "diameter": "backbone diameter (m), with `youngs_modulus`",
        "youngs_modulus": "Young's modulus $E$ (Pa), with `diameter`",
        "torque_arc_lengths": "where the actuator torques act (m), increasing, the last "
        "at the tip",
        "max_torque": "largest torque magnitude of an actuator (N m)",
    },
}

DEFAULTS = {
    ("[[tendons]]", "end"): "the tip",
    ("type = concentric_tendon", "cross_section_radius"): "tube 1's outer radius",
    ("type = planar_tendon", "torque_arc_lengths"): "$L/2$ and $L$",
    ("type = concentric_tube", "model"): '`"loaded"`',
}

KINDS = {
    ("type = concentric_tube", "model"): "string",
}
