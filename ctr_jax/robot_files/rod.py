"""`type = "rod"`: one Cosserat or Kirchhoff rod."""

from typing import Any

from ._common import base_pose_from_toml, check_top_level, rod_from_table, rod_table
from ._schema import RobotFileError


def from_toml(data: dict[str, Any], source: str):
    """`type = "rod"`: a `[rod]` table and an optional `[base]` table."""
    check_top_level(data, ("rod", "base"), source)
    if "rod" not in data:
        raise RobotFileError(f"{source}: [rod]: missing required table")
    rod = rod_table(data["rod"], "rod", source)
    position, rotation = base_pose_from_toml(data, source)
    return rod_from_table(rod, position, rotation)
