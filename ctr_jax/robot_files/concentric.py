"""`type = "concentric_tube"`: `[[tubes]]` (innermost first), optional `[base]` and
`model`."""

from typing import Any

import numpy as np

from ..models.concentric import make_robot
from ..models.concentric_tubes import (
    AbstractPrecurvature,
    ConstantPrecurvature,
    PolynomialPrecurvature,
    TabulatedPrecurvature,
    Tube,
)
from ._common import base_pose_from_toml, check_section_and_moduli, check_top_level
from ._schema import Key, RobotFileError, check_table, non_negative, positive


def _tube_keys():
    return {
        "outer_diameter": Key("number", required=True, check=positive),
        "inner_diameter": Key("number", default=0.0, check=non_negative),
        "straight_length": Key("number", required=True, check=non_negative),
        "curved_length": Key("number", required=True, check=non_negative),
        "curvature": Key("number"),
        "precurvature": Key("table"),
        "youngs_modulus": Key("number", required=True, check=positive),
        "shear_modulus": Key("number", check=positive),
        "poisson_ratio": Key(
            "number", check=lambda x: None if -1.0 < x < 0.5 else "must lie in (-1, 0.5)"
        ),
    }


def _precurvature_keys():
    return {
        "kind": Key(
            "string", required=True, choices=("constant", "polynomial", "tabulated")
        ),
        "curvature": Key("number"),
        "coefficients_x": Key("vector"),
        "coefficients_y": Key("vector"),
        "coefficients_z": Key("vector"),
        "arc_lengths": Key("vector"),
        "values": Key("tables"),
        "curvature_x": Key("vector"),
        "curvature_y": Key("vector"),
        "curvature_z": Key("vector"),
    }


def _precurvature_from_toml(table, where, source) -> AbstractPrecurvature:
    p = check_table(table, _precurvature_keys(), table=where, source=source)
    kind = p["kind"]
    allowed = {
        "constant": {"curvature"},
        "polynomial": {"coefficients_x", "coefficients_y", "coefficients_z"},
        "tabulated": {"arc_lengths", "curvature_x", "curvature_y", "curvature_z"},
    }[kind]
    for key, value in p.items():
        if key != "kind" and value is not None and key not in allowed:
            raise RobotFileError(
                f"{source}: [{where}] {key}: not a key of kind = {kind!r} "
                f"(allowed: {', '.join(sorted(allowed))})"
            )
    if kind == "constant":
        if p["curvature"] is None:
            raise RobotFileError(f"{source}: [{where}] curvature: missing required key")
        return ConstantPrecurvature(p["curvature"])
    if kind == "polynomial":
        rows = [p[f"coefficients_{a}"] or [] for a in "xyz"]
        if not any(rows):
            raise RobotFileError(
                f"{source}: [{where}] coefficients_x: give at least one of "
                "coefficients_x, coefficients_y, coefficients_z"
            )
        terms = max(len(r) for r in rows)
        c = np.zeros((3, terms))
        for j, r in enumerate(rows):
            c[j, : len(r)] = r
        return PolynomialPrecurvature(c)
    s = p["arc_lengths"]
    if s is None:
        raise RobotFileError(f"{source}: [{where}] arc_lengths: missing required key")
    if len(s) < 2 or not all(b > a for a, b in zip(s, s[1:])):
        raise RobotFileError(
            f"{source}: [{where}] arc_lengths = {s!r}: must be at least 2 increasing values"
        )
    cols = []
    for a in "xyz":
        v = p[f"curvature_{a}"]
        if v is None:
            v = [0.0] * len(s)
        if len(v) != len(s):
            raise RobotFileError(
                f"{source}: [{where}] curvature_{a} = {v!r}: must have {len(s)} entries, "
                "one per arc length"
            )
        cols.append(v)
    return TabulatedPrecurvature(s, np.stack(cols, axis=1))


def tube_from_toml(table: Any, where: str, source: str) -> Tube:
    """One `[[tubes]]` table."""
    t = check_table(table, _tube_keys(), table=where, source=source)
    check_section_and_moduli(t, where, source)
    if (t["curvature"] is None) == (t["precurvature"] is None):
        raise RobotFileError(
            f"{source}: [{where}] curvature: give exactly one of curvature and "
            "[precurvature]"
        )
    if t["straight_length"] + t["curved_length"] <= 0:
        raise RobotFileError(
            f"{source}: [{where}] curved_length = {t['curved_length']!r}: the tube length "
            "straight_length + curved_length must be positive"
        )
    precurvature = (
        None
        if t["precurvature"] is None
        else _precurvature_from_toml(t["precurvature"], f"{where}.precurvature", source)
    )
    return Tube.from_material(
        outer_diameter=t["outer_diameter"],
        inner_diameter=t["inner_diameter"],
        straight_length=t["straight_length"],
        curved_length=t["curved_length"],
        youngs_modulus=t["youngs_modulus"],
        shear_modulus=t["shear_modulus"],
        poisson_ratio=t["poisson_ratio"],
        curvature=t["curvature"],
        precurvature=precurvature,
    )


def from_toml(data: dict[str, Any], source: str):
    """`type = "concentric_tube"`: `[[tubes]]` tables (innermost first), an optional
    `[base]` table, and an optional `model` key: `"loaded"` (default, eq. 3.58),
    `"free_space"` (eqs. 3.19–3.25), `"transmissional_torsion"` or `"bending_only"`
    (the comparison models of 3.3)."""
    check_top_level(data, ("tubes", "base", "model"), source)
    model = data.get("model", "loaded")
    choices = ("loaded", "free_space", "transmissional_torsion", "bending_only")
    if model not in choices:
        raise RobotFileError(
            f"{source}: model = {model!r}: must be one of {', '.join(choices)}"
        )
    tubes = tubes_from_toml(data, source)
    position, rotation = base_pose_from_toml(data, source)
    return make_robot(tubes, model=model, base_position=position, base_rotation=rotation)


def tubes_from_toml(data: dict[str, Any], source: str) -> tuple[Tube, ...]:
    """The `[[tubes]]` tables of a file (innermost first), each checked and nested in
    the next."""
    if "tubes" not in data:
        raise RobotFileError(f"{source}: [[tubes]]: missing required array of tables")
    tubes_data = data["tubes"]
    if not isinstance(tubes_data, list) or not all(isinstance(t, dict) for t in tubes_data):
        raise RobotFileError(
            f"{source}: tubes = {tubes_data!r}: must be an array of tables ([[tubes]])"
        )
    if not tubes_data:
        raise RobotFileError(f"{source}: tubes = []: a robot needs at least one tube")
    tubes = tuple(
        tube_from_toml(t, f"tubes[{i}]", source) for i, t in enumerate(tubes_data)
    )
    for i in range(len(tubes) - 1):
        inner, outer = tubes[i], tubes[i + 1]
        if float(inner.outer_diameter) > float(outer.inner_diameter) + 1e-12:
            raise RobotFileError(
                f"{source}: [tubes[{i}]] outer_diameter = {float(inner.outer_diameter)!r}: "
                f"larger than the inner_diameter = {float(outer.inner_diameter)!r} of "
                f"tubes[{i + 1}] around it (tubes are listed innermost first)"
            )
    return tubes
