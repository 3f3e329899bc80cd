"""Procedural props shared by the tasks: boxes, placement sampling, the colour palette."""
from __future__ import annotations

from dataclasses import dataclass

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


# ---- articulated props: one multibody of box parts, joints for drawers, buttons and taps --------


def _shapes(client: int, parts):
    """parts: [(half_extents (3,), offset (3,))] -> (collision, visual) compound shape ids."""
    halves = [[float(h) for h in half] for half, _ in parts]
    offsets = [[float(o) for o in off] for _, off in parts]
    col = pb.createCollisionShapeArray(
        [pb.GEOM_BOX] * len(parts), halfExtents=halves, collisionFramePositions=offsets, physicsClientId=client
    )
    vis = pb.createVisualShapeArray(
        [pb.GEOM_BOX] * len(parts), halfExtents=halves, visualFramePositions=offsets, physicsClientId=client
    )
    return col, vis


@dataclass
class Link:
    """One moving (or fixed) part of an articulated prop.

    parts: [(half_extents (3,) m, offset (3,) m)] boxes in the link frame; position: the joint
    (= link frame) in the parent's frame, m; joint: pb.JOINT_PRISMATIC / JOINT_REVOLUTE /
    JOINT_FIXED; axis: the joint axis in the link frame; parent: 0 = the base, k = link k-1;
    limits: (lower, upper) m or rad (pybullet enforces them softly); friction_n: a velocity motor of
    that force holding the joint still, so a pushed button / pulled drawer stays where it was left;
    damping: N s/m or N m s/rad, applied explicitly by pybullet, so damping * time step must stay well
    below the link's mass (prismatic) or inertia about the axis (revolute), else it drives the joint.
    """

    name: str
    parts: list
    position: tuple
    joint: int
    axis: tuple = (0.0, 0.0, 1.0)
    parent: int = 0
    mass_kg: float = 0.1
    rgb: tuple = (0.5, 0.5, 0.5)
    limits: tuple = (0.0, 0.0)
    friction_n: float = 2.0
    damping: float = 1.0


def articulated(client: int, base_parts, links: list[Link], position, yaw_rad: float = 0.0,
                base_rgb=(0.5, 0.5, 0.5)) -> tuple[int, list[int]]:
    """A static (fixed-base) multibody: base boxes + links. Returns (body id, joint indices of the
    non-fixed links, in `links` order)."""
    base_col, base_vis = _shapes(client, base_parts)
    cols, viss = zip(*(_shapes(client, ln.parts) for ln in links)) if links else ((), ())
    n = len(links)
    body = pb.createMultiBody(
        baseMass=0.0,
        baseCollisionShapeIndex=base_col,
        baseVisualShapeIndex=base_vis,
        basePosition=[float(v) for v in position],
        baseOrientation=pb.getQuaternionFromEuler([0, 0, float(yaw_rad)]),
        linkMasses=[ln.mass_kg for ln in links],
        linkCollisionShapeIndices=list(cols),
        linkVisualShapeIndices=list(viss),
        linkPositions=[[float(v) for v in ln.position] for ln in links],
        linkOrientations=[[0, 0, 0, 1]] * n,
        linkInertialFramePositions=[[0, 0, 0]] * n,
        linkInertialFrameOrientations=[[0, 0, 0, 1]] * n,
        linkParentIndices=[ln.parent for ln in links],
        linkJointTypes=[ln.joint for ln in links],
        linkJointAxis=[[float(v) for v in ln.axis] for ln in links],
        useMaximalCoordinates=False,
        physicsClientId=client,
    )
    pb.changeVisualShape(body, -1, rgbaColor=[*base_rgb, 1.0], physicsClientId=client)
    pb.changeDynamics(body, -1, lateralFriction=1.0, physicsClientId=client)
    moving = []
    for k, ln in enumerate(links):
        pb.changeVisualShape(body, k, rgbaColor=[*ln.rgb, 1.0], physicsClientId=client)
        pb.changeDynamics(body, k, lateralFriction=1.0, linearDamping=0.0, angularDamping=0.0,
                          jointDamping=ln.damping, physicsClientId=client)
        if ln.joint != pb.JOINT_FIXED:
            pb.changeDynamics(body, k, jointLowerLimit=ln.limits[0], jointUpperLimit=ln.limits[1], physicsClientId=client)
            # pybullet's default velocity motor would lock the joint: replace it with a weak one (friction).
            pb.setJointMotorControl2(body, k, pb.VELOCITY_CONTROL, targetVelocity=0.0, force=ln.friction_n,
                                     physicsClientId=client)
            moving.append(k)
    return body, moving


def in_frame(position, yaw_rad: float, local) -> np.ndarray:
    """A point given in a prop's frame (origin `position`, yaw about z) -> panda_link0, (3,) m."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    lx, ly, lz = (float(v) for v in local)
    return np.array([position[0] + c * lx - s * ly, position[1] + s * lx + c * ly, position[2] + lz])
