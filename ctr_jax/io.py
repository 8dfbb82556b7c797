"""Robot files: kept as an alias of [`ctr_jax.robot_files`][] (its former name).

New code imports from `ctr_jax.robot_files`, or uses `ctr_jax.load_robot`.
"""

from .robot_files import RobotFileError as RobotFileError
from .robot_files import builtin_robots as builtin_robots
from .robot_files import load_robot as load_robot
from .robot_files import read_toml as read_toml
from .robot_files import resolve_builtin as resolve_builtin
from .robot_files import resolve_robot_path as resolve_robot_path
from .robot_files import robot_from_dict as robot_from_dict

__all__ = [
    "RobotFileError",
    "builtin_robots",
    "load_robot",
    "read_toml",
    "resolve_builtin",
    "resolve_robot_path",
    "robot_from_dict",
]
