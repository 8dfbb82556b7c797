"""`type = "planar_tendon"`: the planar point-moment robot of 5.4.3."""

import math

from ..models.planar import PlanarTendonRobot
from ._common import check_top_level
from ._schema import Key, RobotFileError, check_table, positive


def from_toml(data, source: str) -> PlanarTendonRobot:
    """`type = "planar_tendon"`: `length` (m), `bending_stiffness` (N m²) or both
    `diameter` (m) and `youngs_modulus` (Pa), optional `torque_arc_lengths` (m, the
    last the tip; default L/2 and L) and `max_torque` (N m, default 0.2)."""
    keys = {
        "length": Key("number", required=True, check=positive),
        "bending_stiffness": Key("number", check=positive),
        "diameter": Key("number", check=positive),
        "youngs_modulus": Key("number", check=positive),
        "torque_arc_lengths": Key("vector"),
        "max_torque": Key("number", default=0.2, check=positive),
    }
    check_top_level(data, tuple(keys), source)
    t = check_table({k: v for k, v in data.items() if k != "type"}, keys, table="",
                    source=source)
    material = t["diameter"] is not None and t["youngs_modulus"] is not None
    if (t["bending_stiffness"] is None) == (not material):
        raise RobotFileError(f"{source}: give bending_stiffness, or diameter and "
                             f"youngs_modulus (not both)")
    EI = (t["bending_stiffness"] if t["bending_stiffness"] is not None
          else t["youngs_modulus"] * math.pi * t["diameter"] ** 4 / 64.0)
    try:
        return PlanarTendonRobot(t["length"], EI, torque_arc_lengths=t["torque_arc_lengths"],
                                 max_torque=t["max_torque"])
    except ValueError as e:
        raise RobotFileError(f"{source}: {e}") from None
