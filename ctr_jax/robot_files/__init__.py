"""Robot files (TOML): one file describes one robot; `type` picks the family.

Files are data: nothing in them is evaluated as code. Every malformed file is refused
with a [`RobotFileError`][] whose one-line message names the key and the value.

This package is the only part of ctr-jax that knows the file format: one module per
family (`rod`, `concentric`, `tendon`, `planar`, `concentric_tendon`) turns a validated
table into a model with the model's own constructors; the models import nothing from
here.
"""

import importlib
import math
import tomllib
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ._schema import RobotFileError

if TYPE_CHECKING:  # importing the package (for its error class) does not import JAX
    from .._core.problem import AbstractRobotModel

# type -> "module:function" of a parser `fn(data: dict, source: str) -> model`.
ROBOT_TYPES: dict[str, str] = {
    "rod": "ctr_jax.robot_files.rod:from_toml",
    "concentric_tube": "ctr_jax.robot_files.concentric:from_toml",
    "concentric_tendon": "ctr_jax.robot_files.concentric_tendon:from_toml",
    "tendon": "ctr_jax.robot_files.tendon:from_toml",
    "planar_tendon": "ctr_jax.robot_files.planar:from_toml",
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


BUILTIN_DIR = Path(__file__).parent.parent / "robots"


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


def load_robot(path: str | Path) -> "AbstractRobotModel":
    """Read a robot file and build its model (a [`Rod`][], a concentric-tube robot, …).

    `path` may also name a built-in robot (see [`builtin_robots`][]), e.g.
    `load_robot("table5_1")`. Raises [`RobotFileError`][] for a malformed file."""
    path = resolve_robot_path(path)
    data = read_toml(path)
    return robot_from_dict(data, source=str(path))


def robot_from_dict(data: dict[str, Any], source: str = "<robot>") -> "AbstractRobotModel":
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
    parse = getattr(module, fn_name)
    try:
        return parse(data, source)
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


__all__ = [
    "ROBOT_TYPES",
    "RobotFileError",
    "builtin_robots",
    "load_robot",
    "read_toml",
    "resolve_builtin",
    "resolve_robot_path",
    "robot_from_dict",
]
