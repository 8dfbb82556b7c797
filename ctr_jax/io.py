"""Robot files (TOML): one file describes one robot; `type` picks the family.

Files are data: nothing in them is evaluated as code. Every malformed file is refused
with a [`RobotFileError`][] whose one-line message names the key and the value.
"""

import importlib
import math
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from ._core.problem import AbstractRobotModel
from ._schema import Key, RobotFileError, check_table, non_negative, positive

# type -> "module:function" of a parser `fn(data: dict, source: str) -> model`.
ROBOT_TYPES: dict[str, str] = {
    "rod": "ctr_jax.io:rod_from_toml",
    "concentric_tube": "ctr_jax.models.concentric:from_toml",
    "tendon": "ctr_jax.models.tendon:from_toml",
    "planar_tendon": "ctr_jax.models.planar:from_toml",
}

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


def read_toml(path: str | Path) -> dict[str, Any]:
    """Parse a TOML file, turning every problem into a one-line [`RobotFileError`][]."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as e:
        line = path.read_bytes()[: e.start].count(b"\n") + 1
        raise RobotFileError(
            f"{path}: not a text file in UTF-8 (byte 0x{e.object[e.start]:02x} on line "
            f"{line}); TOML files are UTF-8"
        ) from None
    except IsADirectoryError:
        raise RobotFileError(f"{path}: a folder, not a robot file") from None
    except FileNotFoundError:
        raise RobotFileError(
            f"{path}: no such file (built-in robots: {', '.join(builtin_robots())})"
        ) from None
    except OSError as e:
        raise RobotFileError(f"{path}: cannot read ({e.strerror})") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise RobotFileError(f"{path}: not valid TOML ({e})") from None


BUILTIN_DIR = Path(__file__).parent / "robots"


def builtin_robots() -> list[str]:
    """Names of the robot files shipped with ctr-jax (the dissertation's robots)."""
    return sorted(p.stem for p in BUILTIN_DIR.glob("*.toml"))


def resolve_builtin(path: str | Path, suffix: str) -> Path:
    """`path` itself if it exists, else the file of that name with `suffix` shipped
    with ctr-jax (robot files, trajectories), else `path` unchanged."""
    path = Path(path)
    if path.exists():
        return path
    candidate = BUILTIN_DIR / (path.stem + suffix)
    if path.parent == Path(".") and candidate.exists():
        return candidate
    return path


def resolve_robot_path(path: str | Path) -> Path:
    """`path` itself if it exists, else the built-in robot file of that name
    (`"table5_1"` or `"table5_1.toml"`)."""
    return resolve_builtin(path, ".toml")


def load_robot(path: str | Path) -> AbstractRobotModel:
    """Read a robot file and build its model (a [`Rod`][], a concentric-tube robot, …).

    `path` may also name a built-in robot (see [`builtin_robots`][]), e.g.
    `load_robot("table5_1")`. Raises [`RobotFileError`][] for a malformed file."""
    path = resolve_robot_path(path)
    data = read_toml(path)
    return robot_from_dict(data, source=str(path))


def robot_from_dict(data: dict[str, Any], source: str = "<robot>") -> AbstractRobotModel:
    """Build a model from the parsed contents of a robot file."""
    if "type" not in data:
        raise RobotFileError(
            f"{source}: type: missing required key (one of {', '.join(ROBOT_TYPES)})"
        )
    kind = data["type"]
    if not isinstance(kind, str) or kind not in ROBOT_TYPES:
        raise RobotFileError(
            f"{source}: type = {kind!r}: unknown robot type (one of {', '.join(ROBOT_TYPES)})"
        )
    _check_magnitudes(data, source)
    module_name, fn_name = ROBOT_TYPES[kind].split(":")
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError:
        raise RobotFileError(
            f"{source}: type = {kind!r}: this robot type is not available in this version"
        ) from None
    try:
        return getattr(module, fn_name)(data, source)
    except RobotFileError:
        raise
    except (TypeError, ValueError, KeyError, IndexError, AttributeError, OverflowError,
            ZeroDivisionError) as e:
        # The class of every value the schema's own checks did not foresee (a table
        # where a number belongs, a list of lists, ...): still one line, naming the file.
        raise RobotFileError(
            f"{source}: not a valid {kind} robot file: {type(e).__name__}: {e}"
        ) from None


#: Largest magnitude of any number in a robot file (SI units: a Young's modulus is
#: ~1e11 Pa); beyond it products overflow before any physical check could name the key.
LARGEST_VALUE = 1e15


def _check_magnitudes(data, source, where=""):
    """Refuse non-finite numbers and numbers beyond [`LARGEST_VALUE`][] anywhere in the
    file, naming the key."""
    items = data.items() if isinstance(data, dict) else enumerate(data)
    for k, v in items:
        if not isinstance(k, str):  # a list entry
            key = f"{where}[{k}]"
        else:
            key = f"{where}.{k}" if where else k
        if isinstance(v, (dict, list)):
            _check_magnitudes(v, source, key)
        elif isinstance(v, float) and not math.isfinite(v):
            raise RobotFileError(f"{source}: {key} = {v}: must be finite")
        elif isinstance(v, (int, float)) and not isinstance(v, bool) and abs(v) > LARGEST_VALUE:
            raise RobotFileError(
                f"{source}: {key} = {v:g}: out of range (|value| <= {LARGEST_VALUE:g} in "
                "SI units)")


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


def rod_from_toml(data: dict[str, Any], source: str):
    """`type = "rod"`: a `[rod]` table and an optional `[base]` table."""
    check_top_level(data, ("rod", "base"), source)
    if "rod" not in data:
        raise RobotFileError(f"{source}: [rod]: missing required table")
    rod = rod_table(data["rod"], "rod", source)
    position, rotation = base_pose_from_toml(data, source)
    return rod_from_table(rod, position, rotation)


def rod_from_table(rod: dict[str, Any], position, rotation):
    """The [`Rod`][] of a table validated by [`rod_table`][], at a base pose."""
    from .models.rod import Rod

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


__all__ = ["RobotFileError", "builtin_robots", "load_robot", "robot_from_dict", "read_toml"]
