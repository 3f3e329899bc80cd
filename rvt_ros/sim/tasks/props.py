"""Procedural props shared by the tasks: boxes, placement sampling, the colour palette."""
from __future__ import annotations

import numpy as np
import pybullet as pb

#: Colour names -> RGB in [0, 1] (RLBench's palette, so variations read the same).
COLORS: dict[str, tuple[float, float, float]] = {
    "red": (1.0, 0.0, 0.0),
    "maroon": (0.5, 0.0, 0.0),
    "lime": (0.0, 1.0, 0.0),
    "green": (0.0, 0.5, 0.0),
    "blue": (0.0, 0.0, 1.0),
    "navy": (0.0, 0.0, 0.5),
    "yellow": (1.0, 1.0, 0.0),
    "cyan": (0.0, 1.0, 1.0),
    "magenta": (1.0, 0.0, 1.0),
    "silver": (0.75, 0.75, 0.75),
    "gray": (0.5, 0.5, 0.5),
    "orange": (1.0, 0.5, 0.0),
    "olive": (0.5, 0.5, 0.0),
    "purple": (0.5, 0.0, 0.5),
    "teal": (0.0, 0.5, 0.5),
    "azure": (0.0, 0.5, 1.0),
    "violet": (0.5, 0.0, 1.0),
    "rose": (1.0, 0.0, 0.5),
    "black": (0.0, 0.0, 0.0),
    "white": (1.0, 1.0, 1.0),
}
COLOR_NAMES = tuple(COLORS)

#: Where props may stand on the table, panda_link0 metres: in reach, inside Workspace.sim_table().
AREA_X = (0.35, 0.70)
AREA_Y = (-0.28, 0.28)
#: Friction of pushed props: lower than pybullet's default 0.5..1, or pushed blocks spin.
PROP_FRICTION = 0.4


def box(
    client: int,
    half_extents_m,
    position,
    yaw_rad: float = 0.0,
    rgb=(0.5, 0.5, 0.5),
    mass_kg: float = 0.1,
    friction: float = PROP_FRICTION,
) -> int:
    """A box body; mass 0 makes it static. Returns its pybullet body id."""
    half = [float(h) for h in half_extents_m]
    col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=client)
    vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=half, rgbaColor=[*rgb, 1.0], physicsClientId=client)
    body = pb.createMultiBody(
        baseMass=mass_kg,
        baseCollisionShapeIndex=col,
        baseVisualShapeIndex=vis,
        basePosition=[float(v) for v in position],
        baseOrientation=pb.getQuaternionFromEuler([0, 0, float(yaw_rad)]),
        physicsClientId=client,
    )
    pb.changeDynamics(
        body, -1, lateralFriction=friction, spinningFriction=0.001, rollingFriction=0.0, physicsClientId=client
    )
    return body


def sample_positions(
    rng: np.random.Generator, radii_m, clearance_m: float, area_x=AREA_X, area_y=AREA_Y, tries: int = 2000
) -> np.ndarray:
    """Table positions (n, 2) m for props with footprint radii (n,) m, in the area, with at least
    clearance_m between footprints (room for the fingers). Rejection sampling, in order."""
    radii = [float(r) for r in radii_m]
    points: list[np.ndarray] = []
    for _ in range(tries):
        if len(points) == len(radii):
            break
        k = len(points)
        p = np.array([rng.uniform(*area_x), rng.uniform(*area_y)])
        if all(np.linalg.norm(p - q) >= radii[k] + radii[i] + clearance_m for i, q in enumerate(points)):
            points.append(p)
    if len(points) < len(radii):
        raise RuntimeError(f"could not place {len(radii)} props in {area_x} x {area_y}")
    return np.array(points)
