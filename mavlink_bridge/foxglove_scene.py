"""The 3D scene of a run as `foxglove.SceneEntity` lists, legible at the scale of the whole zone.

Two groups, on two topics, so that the last message of each topic holds all of its group (a
viewer that seeks shows the last message per topic, not the history):

* the world (`world_entities`, on "/scene", at each slot start): risk sources, subarea outlines,
  GERs coloured by available compute, the airship;
* the fleet (`fleet_entities`, on "/scene/fleet", about once per simulated second): each UAV as an
  arrow along its heading with its name, its trajectory up to where it is now, the subarea it
  serves tinted in its colour, and, while it transmits a task, a line to the GER or airship that
  serves it.

Sizes that must be seen over a 50 km zone scale with its extent (`marker_size`: 1/100 of the
larger side, at least 2 m); lines and labels are a fixed number of pixels at any zoom. A risk
source is drawn at its true size, solid, inside a translucent disc of at least half a marker
radius, so that a 30 m obstacle is still seen from 70 km away.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from foxglove.messages import (
    ArrowPrimitive,
    Color,
    CubePrimitive,
    CylinderPrimitive,
    LinePrimitive,
    LinePrimitiveLineType,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SpherePrimitive,
    TextPrimitive,
    Timestamp,
    Vector3,
)

MAP_FRAME = "map"
# Per-vehicle colours (matplotlib's tab10), in order of registration: uav0 blue, uav1 orange, ...
PALETTE = [
    (0.122, 0.467, 0.706),
    (1.000, 0.498, 0.055),
    (0.173, 0.627, 0.173),
    (0.839, 0.153, 0.157),
    (0.580, 0.404, 0.741),
    (0.549, 0.337, 0.294),
    (0.890, 0.467, 0.761),
    (0.498, 0.498, 0.498),
    (0.737, 0.741, 0.133),
    (0.090, 0.745, 0.812),
]
OBSTACLE_COLOR = Color(r=0.85, g=0.35, b=0.30, a=0.9)
OBSTACLE_HALO = Color(r=0.85, g=0.35, b=0.30, a=0.35)
SUBAREA_COLOR = Color(r=0.2, g=0.5, b=1.0, a=0.9)
AIRSHIP_COLOR = Color(r=0.92, g=0.92, b=0.97, a=1.0)
LABEL_PX = 14.0
VEHICLE_SCALE = 4.0
"""A UAV's arrow is this many markers long (2 km over a 50 km zone)."""
TRACK_POINTS = 2000
"""A trajectory keeps at most this many points (evenly thinned, the newest always kept)."""


@dataclass
class VehicleView:
    """What the scene shows of one UAV now: where it is (x, y, z ENU m), where it has been,
    the subarea it serves (x0, y0, x1, y1) and, while it transmits, the point it transmits to."""

    position: tuple[float, float, float]
    track: Sequence[tuple[float, float, float]] = ()
    area: tuple[float, float, float, float] | None = None
    link_to: tuple[float, float, float] | None = None
    label: str = ""


def yaw_quaternion(yaw: float) -> Quaternion:
    """The rotation by `yaw` rad about +z (ENU: counter-clockwise from east)."""
    return Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))


def pose(x: float, y: float, z: float, yaw: float = 0.0) -> Pose:
    return Pose(position=Vector3(x=float(x), y=float(y), z=float(z)), orientation=yaw_quaternion(yaw))


def availability_color(fraction: float) -> Color:
    """Red at 0 available compute, green at 1."""
    f = min(max(float(fraction), 0.0), 1.0)
    return Color(r=1.0 - f, g=f, b=0.0, a=1.0)


def extent(obstacles: Sequence | None, subareas: Sequence | None, gers: Sequence | None) -> float:
    """The larger side of the bounding box of the scene's static parts, in metres (0 if empty)."""
    xs: list[float] = []
    ys: list[float] = []
    for x0, y0, x1, y1 in subareas or []:
        xs += [x0, x1]
        ys += [y0, y1]
    for x, y, *_ in list(obstacles or []) + list(gers or []):
        xs.append(x)
        ys.append(y)
    if not xs:
        return 0.0
    return float(max(max(xs) - min(xs), max(ys) - min(ys)))


def marker_size(zone_extent: float) -> float:
    """The side of a marker that must be seen over the whole zone: 1/100 of it, at least 2 m."""
    return max(zone_extent / 100.0, 2.0)


def _label(text: str, x: float, y: float, z: float, color: Color) -> TextPrimitive:
    return TextPrimitive(
        pose=pose(x, y, z), billboard=True, font_size=LABEL_PX, scale_invariant=True, color=color, text=text
    )


def world_entities(
    stamp: Timestamp, *, obstacles=None, subareas=None, gers=None, airship=None, zone_extent: float = 0.0
) -> list[SceneEntity]:
    """Entities "obstacles", "subareas", "gers", "airship" for the groups given (None: left out).

    obstacles (x, y, radius, height); subareas (x0, y0, x1, y1); gers (x, y, available fraction);
    airship (x, y, z).
    """
    m = marker_size(zone_extent)
    out = []

    def entity(id_: str, **primitives) -> None:
        out.append(SceneEntity(timestamp=stamp, frame_id=MAP_FRAME, id=id_, **primitives))

    if obstacles is not None:
        solids = [
            CylinderPrimitive(
                pose=pose(x, y, h / 2),
                size=Vector3(x=2 * r, y=2 * r, z=h),
                bottom_scale=1.0,
                top_scale=1.0,
                color=OBSTACLE_COLOR,
            )
            for x, y, r, h in obstacles
        ]
        halos = [
            CylinderPrimitive(
                pose=pose(x, y, 0.5),
                size=Vector3(x=max(2 * r, m), y=max(2 * r, m), z=1.0),
                bottom_scale=1.0,
                top_scale=1.0,
                color=OBSTACLE_HALO,
            )
            for x, y, r, h in obstacles
        ]
        entity("obstacles", cylinders=solids + halos)
    if subareas is not None:
        entity(
            "subareas",
            lines=[
                LinePrimitive(
                    type=LinePrimitiveLineType.LineLoop,
                    pose=pose(0, 0, 0),
                    thickness=2.0,
                    scale_invariant=True,
                    color=SUBAREA_COLOR,
                    points=[Point3(x=x0, y=y0), Point3(x=x1, y=y0), Point3(x=x1, y=y1), Point3(x=x0, y=y1)],
                )
                for x0, y0, x1, y1 in subareas
            ],
        )
    if gers is not None:
        entity(
            "gers",
            cubes=[
                CubePrimitive(pose=pose(x, y, m / 4), size=Vector3(x=m, y=m, z=m / 2), color=availability_color(f))
                for x, y, f in gers
            ],
        )
    if airship is not None:
        x, y, z = airship
        entity(
            "airship",
            spheres=[
                SpherePrimitive(pose=pose(x, y, z), size=Vector3(x=3 * m, y=1.5 * m, z=1.5 * m), color=AIRSHIP_COLOR)
            ],
            lines=[
                LinePrimitive(
                    type=LinePrimitiveLineType.LineStrip,
                    pose=pose(0, 0, 0),
                    thickness=1.0,
                    scale_invariant=True,
                    color=AIRSHIP_COLOR,
                    points=[Point3(x=x, y=y, z=0.0), Point3(x=x, y=y, z=z)],
                )
            ],
            texts=[_label("airship", x, y, z + m, AIRSHIP_COLOR)],
        )
    return out


def thin(points: Sequence, keep: int = TRACK_POINTS) -> list:
    """At most `keep` of `points`, evenly spaced, the first and the last always among them."""
    n = len(points)
    if n <= keep:
        return list(points)
    step = (n - 1) / (keep - 1)
    return [points[round(i * step)] for i in range(keep)]


def heading(track: Sequence, position: Sequence) -> float:
    """The direction of travel (rad from +x, counter-clockwise) from the last point of `track`
    that differs from `position`; 0 when it has not moved."""
    x, y = position[0], position[1]
    for p in reversed(track):
        if math.hypot(x - p[0], y - p[1]) > 1e-6:
            return math.atan2(y - p[1], x - p[0])
    return 0.0


def fleet_entities(
    stamp: Timestamp,
    vehicles: Mapping[str, VehicleView],
    colors: Mapping[str, tuple[float, float, float]],
    zone_extent: float = 0.0,
) -> list[SceneEntity]:
    """One entity per UAV ("uav/<name>": arrow, label, served subarea, offload line) and one per
    trajectory ("trajectory/<name>"); colours (r, g, b) per vehicle name."""
    m = marker_size(zone_extent)
    out = []
    for name, v in vehicles.items():
        rgb = colors[name]
        color = Color(r=rgb[0], g=rgb[1], b=rgb[2], a=1.0)
        x, y, z = (float(c) for c in v.position)
        points = thin(list(v.track) + [(x, y, z)])
        yaw = heading(v.track, v.position)
        lines = []
        if v.link_to is not None:
            lx, ly, lz = (float(c) for c in v.link_to)
            lines.append(
                LinePrimitive(
                    type=LinePrimitiveLineType.LineStrip,
                    pose=pose(0, 0, 0),
                    thickness=4.0,
                    scale_invariant=True,
                    color=Color(r=1.0, g=1.0, b=1.0, a=0.95),
                    points=[Point3(x=x, y=y, z=z), Point3(x=lx, y=ly, z=lz)],
                )
            )
        cubes = []
        if v.area is not None:
            x0, y0, x1, y1 = v.area
            cubes.append(
                CubePrimitive(
                    pose=pose((x0 + x1) / 2, (y0 + y1) / 2, 0.0),
                    size=Vector3(x=abs(x1 - x0), y=abs(y1 - y0), z=0.5),
                    color=Color(r=rgb[0], g=rgb[1], b=rgb[2], a=0.25),
                )
            )
        a = VEHICLE_SCALE * m  # centred on the UAV, pointing along its heading
        arrow = ArrowPrimitive(
            pose=pose(x - 0.75 * a * math.cos(yaw), y - 0.75 * a * math.sin(yaw), z, yaw),
            shaft_length=a,
            shaft_diameter=a / 4,
            head_length=a / 2,
            head_diameter=a / 1.6,
            color=color,
        )
        out.append(
            SceneEntity(
                timestamp=stamp,
                frame_id=MAP_FRAME,
                id=f"uav/{name}",
                arrows=[arrow],
                cubes=cubes,
                lines=lines,
                texts=[_label(v.label or name, x, y, z + a, color)],
            )
        )
        out.append(
            SceneEntity(
                timestamp=stamp,
                frame_id=MAP_FRAME,
                id=f"trajectory/{name}",
                lines=[
                    LinePrimitive(
                        type=LinePrimitiveLineType.LineStrip,
                        pose=pose(0, 0, 0),
                        thickness=3.0,
                        scale_invariant=True,
                        color=color,
                        points=[Point3(x=float(px), y=float(py), z=float(pz)) for px, py, pz in points],
                    )
                ],
            )
        )
    return out
