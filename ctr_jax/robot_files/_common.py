"""Tables shared by several robot families: `[base]`, `[rod]`/`[backbone]` and its
sections, and the section and moduli checks of rods and tubes."""

import math
from typing import Any

import numpy as np

from ..models.rod import Rod
from ._schema import Key, RobotFileError, check_table, non_negative, positive

BASE_KEYS = {
    "position": Key("vector3", default=[0.0, 0.0, 0.0]),
    "rotation": Key("matrix3"),
    "euler_xyz": Key("vector3"),
}

ROD_KEYS = {
    "length": Key("number", required=True, check=positive),
    "outer_diameter": Key("number", required=True, check=positive),
    "inner_diameter": Key("number", default=0.0, check=non_negative),
    "youngs_modulus": Key("number", required=True, check=positive),
    "shear_modulus": Key("number", check=positive),
    "poisson_ratio": Key(
        "number", check=lambda x: None if -1.0 < x < 0.5 else "must lie in (-1, 0.5)"
    ),
    "model": Key("string", default="kirchhoff", choices=("kirchhoff", "cosserat")),
    "weight_per_length": Key("vector3", default=[0.0, 0.0, 0.0]),
    "sections": Key("tables", default=[]),
}

SECTION_KEYS = {
    "length": Key("number", required=True, check=positive),
    "curvature": Key("number"),
    "curvature_vector": Key("vector3"),
}


def base_pose_from_toml(data: dict[str, Any], source: str):
    """The optional `[base]` table: `position` (m) and either `rotation` (3×3) or
    `euler_xyz` (rad, $R = R_x R_y R_z$). Returns (position, rotation) as NumPy."""
    base = check_table(data.get("base", {}), BASE_KEYS, table="base", source=source)
    if base["rotation"] is not None and base["euler_xyz"] is not None:
        raise RobotFileError(f"{source}: [base]: give rotation or euler_xyz, not both")
    if base["rotation"] is not None:
        R = np.asarray(base["rotation"])
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-9) or np.linalg.det(R) < 0:
            raise RobotFileError(
                f"{source}: [base] rotation = {base['rotation']}: not a rotation matrix"
            )
    elif base["euler_xyz"] is not None:
        a, b, c = base["euler_xyz"]
        R = _rx(a) @ _ry(b) @ _rz(c)
    else:
        R = np.eye(3)
    return np.asarray(base["position"]), R


def _rx(a):
    return np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])


def _ry(a):
    return np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])


def _rz(a):
    return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])


def check_top_level(data, allowed, source):
    """Refuse unknown top-level keys (`type` is always allowed)."""
    for key in data:
        if key != "type" and key not in allowed:
            raise RobotFileError(
                f"{source}: {key}: unknown key (allowed: type, {', '.join(allowed)})"
            )


def check_section_and_moduli(table: dict[str, Any], name: str, source: str) -> None:
    """Checks shared by rods and tubes: inner diameter below the outer one, and exactly
    one of shear modulus and Poisson ratio."""
    if table["inner_diameter"] >= table["outer_diameter"]:
        raise RobotFileError(
            f"{source}: [{name}] inner_diameter = {table['inner_diameter']!r}: must be "
            f"smaller than outer_diameter = {table['outer_diameter']!r}"
        )
    if (table["shear_modulus"] is None) == (table["poisson_ratio"] is None):
        raise RobotFileError(
            f"{source}: [{name}] shear_modulus: give exactly one of shear_modulus and "
            "poisson_ratio"
        )


def rod_table(table: Any, name: str, source: str) -> dict[str, Any]:
    """Validate a `[rod]`-style table (also the `[backbone]` of a tendon robot)."""
    rod = check_table(table, ROD_KEYS, table=name, source=source)
    check_section_and_moduli(rod, name, source)
    sections = []
    total = 0.0
    for i, sec in enumerate(rod["sections"]):
        where = f"{name}.sections[{i}]"
        sec = check_table(sec, SECTION_KEYS, table=where, source=source)
        if sec["curvature"] is not None and sec["curvature_vector"] is not None:
            raise RobotFileError(
                f"{source}: [{where}]: give curvature or curvature_vector, not both"
            )
        u = (
            sec["curvature_vector"]
            if sec["curvature_vector"] is not None
            else [sec["curvature"] or 0.0, 0.0, 0.0]
        )
        total += sec["length"]
        sections.append((sec["length"], u))
    if total > rod["length"] * (1 + 1e-12):
        raise RobotFileError(
            f"{source}: [{name}] sections: lengths add up to {total} m, more than "
            f"length = {rod['length']} m"
        )
    rod["sections"] = sections
    return rod


def rod_from_table(rod: dict[str, Any], position, rotation):
    """The [`Rod`][] of a table validated by [`rod_table`][], at a base pose."""
    return Rod.from_material(
        rod["length"],
        rod["outer_diameter"],
        rod["youngs_modulus"],
        inner_diameter=rod["inner_diameter"],
        shear_modulus=rod["shear_modulus"],
        poisson_ratio=rod["poisson_ratio"],
        model=rod["model"],
        weight_per_length=rod["weight_per_length"],
        sections=rod["sections"],
        base_position=position,
        base_rotation=rotation,
    )
