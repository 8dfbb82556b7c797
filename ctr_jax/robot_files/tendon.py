"""`type = "tendon"`: a `[backbone]`, `[[tendons]]` and their routes."""

import numpy as np

from ..models.tendon import TENDON_MODELS, TendonRobot, check_route
from ..models.tendon_routes import (
    HelicalRoute,
    PolynomialAngleRoute,
    StraightRoute,
    TabulatedRoute,
)
from ._common import base_pose_from_toml, check_top_level, rod_from_table, rod_table
from ._schema import Key, RobotFileError, check_table, positive


def from_toml(data, source: str) -> TendonRobot:
    """`type = "tendon"`: a `[backbone]` table (the keys of `[rod]`), `[[tendons]]`
    tables, `cross_section_radius` (m), optional `tendon_model` (`"coupled"`, default,
    or `"point_moment"`) and an optional `[base]` table.

    Tendon keys: `route` = `"straight"` (`offset = [x, y]`), `"helical"` (`radius`,
    `turns_per_length`, `phase` = 0), `"polynomial_angle"` (`radius`, `coefficients`:
    angle(s) = c0 + c1 s + …), `"tabulated"` (`arc_lengths`, `x`, `y`: samples of a
    natural cubic spline); and `end` (m, default the backbone length).
    """
    check_top_level(
        data,
        ("backbone", "tendons", "cross_section_radius", "tendon_model", "base"),
        source,
    )
    top = check_table(
        {k: v for k, v in data.items() if k in ("cross_section_radius", "tendon_model")},
        {
            "cross_section_radius": Key("number", required=True, check=positive),
            "tendon_model": Key("string", default="coupled", choices=TENDON_MODELS),
        },
        table="",
        source=source,
    )
    if "backbone" not in data:
        raise RobotFileError(f"{source}: [backbone]: missing required table")
    rod = rod_table(data["backbone"], "backbone", source)
    limit = top["cross_section_radius"]
    routes, ends = tendons_from_toml(data, source, rod["length"], limit)
    position, rotation = base_pose_from_toml(data, source)
    backbone = rod_from_table(rod, position, rotation)
    return TendonRobot(
        backbone,
        routes,
        ends,
        tendon_model=top["tendon_model"],
        cross_section_radius=limit,
    )


def tendons_from_toml(data, source: str, length: float, limit: float | None):
    """The `[[tendons]]` tables of a file: `(routes, ends)`, each route checked
    against `limit` (the largest distance from the centroid, m) on `[0, end]` and each
    end in `(0, length]`."""
    if "tendons" not in data:
        raise RobotFileError(f"{source}: [[tendons]]: missing required tables")
    tables = check_table(
        {"tendons": data["tendons"]}, {"tendons": Key("tables", required=True)},
        table="", source=source,
    )["tendons"]
    if not tables:
        raise RobotFileError(f"{source}: [[tendons]]: at least one tendon is needed")
    routes, ends = [], []
    for i, table in enumerate(tables):
        where = f"tendons[{i}]"
        route, end = _tendon_from_table(table, where, source, length)
        try:
            check_route(route, end, limit, name=f"[{where}] route = {table['route']!r}")
        except ValueError as e:
            raise RobotFileError(f"{source}: {e}") from None
        routes.append(route)
        ends.append(end)
    return routes, ends


_ROUTE_KEYS = {
    "straight": ("offset",),
    "helical": ("radius", "turns_per_length", "phase"),
    "polynomial_angle": ("radius", "coefficients"),
    "tabulated": ("arc_lengths", "x", "y"),
}


def _tendon_from_table(table, where, source, length):
    def nonempty(x):
        return None if len(x) > 0 else "must not be empty"

    spec = {
        "route": Key("string", required=True, choices=tuple(_ROUTE_KEYS)),
        "end": Key("number", default=length, check=positive),
        "offset": Key(
            "vector", check=lambda x: None if len(x) == 2 else "must be [x, y] (2 entries)"
        ),
        "radius": Key("number", check=positive),
        "turns_per_length": Key("number"),
        "phase": Key("number", default=0.0),
        "coefficients": Key("vector", check=nonempty),
        "arc_lengths": Key("vector", check=nonempty),
        "x": Key("vector", check=nonempty),
        "y": Key("vector", check=nonempty),
    }
    t = check_table(table, spec, table=where, source=source)
    kind = t["route"]
    allowed = set(_ROUTE_KEYS[kind]) | {"route", "end"}
    for key in table:
        if key not in allowed:
            raise RobotFileError(
                f"{source}: [{where}] {key}: not a key of route = {kind!r} "
                f"(its keys: {', '.join(sorted(allowed))})"
            )
    for key in _ROUTE_KEYS[kind]:
        if t[key] is None:
            raise RobotFileError(
                f"{source}: [{where}] {key}: missing, required by route = {kind!r}"
            )
    end = t["end"]
    if end > length * (1 + 1e-12):
        raise RobotFileError(
            f"{source}: [{where}] end = {end!r}: beyond the backbone length {length} m"
        )
    if kind == "straight":
        route = StraightRoute(t["offset"])
    elif kind == "helical":
        route = HelicalRoute(t["radius"], t["turns_per_length"], t["phase"])
    elif kind == "polynomial_angle":
        route = PolynomialAngleRoute(t["radius"], t["coefficients"])
    else:
        s, x, y = t["arc_lengths"], t["x"], t["y"]
        if not (len(s) == len(x) == len(y)):
            raise RobotFileError(
                f"{source}: [{where}]: arc_lengths, x and y must have the same length, "
                f"got {len(s)}, {len(x)}, {len(y)}"
            )
        if len(s) < 2 or not all(b > a for a, b in zip(s, s[1:])):
            raise RobotFileError(
                f"{source}: [{where}] arc_lengths = {s!r}: need at least two strictly "
                "increasing samples"
            )
        if s[0] > 0.0 or s[-1] < end * (1 - 1e-12):
            raise RobotFileError(
                f"{source}: [{where}] arc_lengths = {s!r}: samples must cover "
                f"[0, end = {end}] m"
            )
        route = TabulatedRoute(s, np.stack([x, y], axis=1))
    return route, end
