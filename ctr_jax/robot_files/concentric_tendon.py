"""`type = "concentric_tendon"`: concentric tubes whose innermost tube carries tendons:
the `[[tubes]]` of a concentric-tube file and the `[[tendons]]` of a tendon file."""

from typing import Any

from ..models.concentric import make_robot
from ..models.concentric_tendon import ConcentricTendonRobot
from ._common import base_pose_from_toml, check_top_level
from ._schema import Key, RobotFileError, check_table, positive
from .concentric import tubes_from_toml
from .tendon import tendons_from_toml


def from_toml(data: dict[str, Any], source: str) -> ConcentricTendonRobot:
    """`type = "concentric_tendon"`: `[[tubes]]` tables (innermost first, as for
    `concentric_tube`), `[[tendons]]` tables on tube 1 (as for `tendon`, with arc
    lengths along tube 1 from its base: `end` defaults to tube 1's length), an
    optional `cross_section_radius` (m, default tube 1's outer radius) and an
    optional `[base]` table. The tendons follow the point-moment model."""
    check_top_level(data, ("tubes", "tendons", "cross_section_radius", "base"), source)
    top = check_table(
        {k: v for k, v in data.items() if k == "cross_section_radius"},
        {"cross_section_radius": Key("number", check=positive)},
        table="", source=source,
    )
    tubes = tubes_from_toml(data, source)
    length = float(tubes[0].straight_length + tubes[0].curved_length)
    radius = 0.5 * float(tubes[0].outer_diameter)
    limit = radius if top["cross_section_radius"] is None else top["cross_section_radius"]
    if limit > radius * (1 + 1e-12):
        raise RobotFileError(
            f"{source}: cross_section_radius = {limit!r}: larger than tube 1's outer "
            f"radius {radius!r} m (the tendons run on tube 1)"
        )
    routes, ends = tendons_from_toml(data, source, length, limit)
    position, rotation = base_pose_from_toml(data, source)
    tubes_model = make_robot(tubes, base_position=position, base_rotation=rotation)
    return ConcentricTendonRobot(tubes_model, routes, ends, cross_section_radius=limit)
