"""Motion library: straight lines stay on the line, trajectories respect the Franka limits, the
collision-aware planner detours around a tall block, safety rejects bad targets."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rvt_ros.control import gripper, path, safety
from rvt_ros.control.ik import PandaIK
from rvt_ros.control.planner import MotionPlanner, PlanError
from rvt_ros.control.trajectory import Limits, joint_move, stopping, time_parameterize
from rvt_ros.core import franka

DOWN = Rotation.from_euler("xyz", [180, 0, 0], degrees=True).as_quat()


@pytest.fixture(scope="module")
def ik():
    return PandaIK()


@pytest.fixture(scope="module")
def planner(ik):
    return MotionPlanner(ik)


def _within_limits(traj, scale=1.0):
    assert np.all(traj.positions >= franka.Q_MIN - 1e-6) and np.all(traj.positions <= franka.Q_MAX + 1e-6)
    assert np.all(np.abs(traj.velocities) <= franka.DQ_MAX * scale * 1.01)
    assert np.all(np.abs(traj.accelerations) <= franka.DDQ_MAX * 1.0)
    assert np.all(np.diff(traj.times_s) > 0)
    assert np.allclose(traj.velocities[-1], 0.0, atol=1e-6)


def _dense_tool(ik, traj):
    """Tool positions at the samples and at midpoints of the cubic Hermite between them."""
    t, q, dq = traj.times_s, traj.positions, traj.velocities
    h = np.diff(t)[:, None]
    mid = 0.5 * (q[:-1] + q[1:]) + h / 8 * (dq[:-1] - dq[1:])
    return path.tool_positions(ik, np.vstack([q, mid]))


@pytest.mark.parametrize("goal", [[0.5, 0.2, 0.1], [0.65, -0.25, 0.3], [0.35, 0.0, 0.05]])
def test_straight_line_stays_within_5mm(ik, planner, goal):
    q0 = franka.Q_READY
    p0, _ = ik.forward(q0)
    plan = planner.plan(q0, goal, DOWN, ignore_collisions=True)
    assert plan.kind == "line"
    _within_limits(plan.trajectory, Limits().speed_scale)
    dev = path.line_deviation_m(_dense_tool(ik, plan.trajectory), p0, np.array(goal))
    assert dev < 0.005
    dp, dr = ik.pose_error(plan.q_goal, goal, DOWN)
    assert dp < 1e-3 and dr < 0.5


def test_line_rejects_a_branch_switch(ik):
    # half a turn of the wrist about the tool axis cannot be a short straight line near joint 7's limit
    q0 = franka.Q_READY.copy()
    q0[6] = 2.8
    p0, quat0 = ik.forward(q0)
    turned = (Rotation.from_quat(quat0) * Rotation.from_euler("z", 170, degrees=True)).as_quat()
    with pytest.raises(path.PathError):
        path.cartesian_line(ik, q0, p0, turned)


def test_a_line_with_fast_joints_is_halved_not_refused(ik):
    # From an eval episode (open_drawer, seed 100009, the wide preset at step 14000): at the fixed
    # 16 steps joint 5 moved 0.11 rad in one step and the line was refused, though the jump halves
    # with the step (a fast joint near the folded elbow, not a branch switch).
    q0 = np.array([0.3103, 0.3152, -0.3528, -2.7522, 0.8626, 3.0001, -0.1859])
    goal, quat = np.array([0.3444, -0.086, 0.1048]), np.array([-0.9990482, -0.0436194, 0.0, 0.0])
    with pytest.raises(path.PathError, match="joint jump"):
        path.cartesian_line(ik, q0, goal, quat, max_halvings=0)
    wp = path.cartesian_line(ik, q0, goal, quat)
    assert len(wp) > 17 and np.max(np.abs(np.diff(wp, axis=0))) <= 0.1
    p0, _ = ik.forward(q0)
    assert path.line_deviation_m(path.tool_positions(ik, wp), p0, goal) < 1e-3
    dp, dr = ik.pose_error(wp[-1], goal, quat)
    assert dp < 1e-3 and dr < 0.5


def test_joint_move_is_time_optimal_and_within_limits():
    q1 = franka.Q_READY + np.array([0.8, -0.3, 0.5, 0.4, -0.6, 0.3, 1.0])
    for scale in (0.2, 0.5, 1.0):
        lim = Limits(speed_scale=scale, accel_scale=scale, jerk_scale=0.05)
        tr = joint_move(franka.Q_READY, q1, lim)
        _within_limits(tr, scale)
        assert np.allclose(tr.positions[-1], q1)
        # some joint is at its velocity limit somewhere: the move is not needlessly slow
        assert np.max(np.abs(tr.velocities) / lim.velocity) > 0.95
    slow = joint_move(franka.Q_READY, q1, Limits(speed_scale=0.2, accel_scale=0.2)).duration_s
    fast = joint_move(franka.Q_READY, q1, Limits(speed_scale=1.0, accel_scale=1.0)).duration_s
    assert slow > 2 * fast


def test_toppra_line_parameterization_within_limits(ik):
    wp = path.cartesian_line(ik, franka.Q_READY, [0.6, 0.3, 0.2], DOWN)
    tr = time_parameterize(wp)
    _within_limits(tr, Limits().speed_scale)
    assert np.allclose(tr.positions[0], wp[0]) and np.allclose(tr.positions[-1], wp[-1])


def test_a_line_along_a_joint_limit_stays_inside_it(planner):
    # From an eval episode (put_item_in_drawer, seed 100020): the line drives joint 1 onto its limit,
    # and a spline through waypoints on the limit overshot it by 0.002 rad, so the plan was refused.
    q0 = np.array([2.3048, -0.6231, -2.3747, -2.2404, -0.8225, 2.6019, 1.0826])
    quat = np.array([-0.9659258, -0.2588190, 0.0, 0.0])
    plan = planner.plan(q0, np.array([0.489, 0.322, 0.019]), quat)
    assert plan.kind == "line"
    assert plan.trajectory.positions[:, 0].max() > franka.Q_MAX[0] - 0.05  # it does run along the limit
    _within_limits(plan.trajectory)
    safety.check_trajectory(plan.trajectory.positions, plan.trajectory.velocities)


def test_stopping_is_jerk_limited_and_ends_at_rest():
    dq = franka.DQ_MAX * 0.5
    st = stopping(franka.Q_READY, dq, np.zeros(7))
    assert np.allclose(st.velocities[-1], 0, atol=1e-6)
    jerk = np.diff(st.accelerations, axis=0) / np.diff(st.times_s)[:, None]
    assert np.all(np.abs(jerk) <= franka.DDDQ_MAX * 1.01)
    assert st.duration_s < 1.0  # stops within a second from half speed


def _block_cloud(center_xy, size_xy, height_m, table=True):
    x = np.arange(center_xy[0] - size_xy / 2, center_xy[0] + size_xy / 2 + 1e-9, 0.01)
    y = np.arange(center_xy[1] - size_xy / 2, center_xy[1] + size_xy / 2 + 1e-9, 0.01)
    z = np.arange(0.0, height_m + 1e-9, 0.01)
    block = np.stack(np.meshgrid(x, y, z), -1).reshape(-1, 3)
    if not table:
        return block
    tx, ty = np.meshgrid(np.arange(0.2, 0.85, 0.01), np.arange(-0.35, 0.35, 0.01))
    return np.vstack([block, np.stack([tx.ravel(), ty.ravel(), np.zeros(tx.size)], 1)])


def test_planner_detours_over_a_tall_block(ik, planner):
    from rvt_ros.control.collision import ObstacleCloud

    block = dict(center_xy=(0.55, 0.0), size_xy=0.06, height_m=0.2)
    cloud = _block_cloud(**block)
    q0 = ik.solve([0.55, -0.25, 0.1], DOWN, franka.Q_READY)
    goal = [0.55, 0.25, 0.1]
    obs = ObstacleCloud(_block_cloud(**block, table=False))
    straight = planner.plan(q0, goal, DOWN, ignore_collisions=True)
    assert planner.clearance_m(straight.trajectory, obs, 0.04) < 0  # the straight move hits it
    plan = planner.plan(q0, goal, DOWN, ignore_collisions=False, cloud=cloud)
    assert planner.clearance_m(plan.trajectory, obs, 0.04) > 0.01
    assert plan.tool_path[:, 2].max() > 0.3
    dp, _ = ik.pose_error(plan.q_goal, goal, DOWN)
    assert dp < 1e-3


def test_top_down_grasp_is_not_blocked_by_table_or_block(ik, planner):
    cloud = _block_cloud((0.55, 0.1), 0.05, 0.05)
    plan = planner.plan(franka.Q_READY, [0.55, 0.1, 0.025], DOWN, ignore_collisions=False, cloud=cloud)
    # the last stretch descends along the tool axis
    assert plan.kind.endswith("line")
    assert plan.tool_path[-1, 2] == pytest.approx(0.025, abs=1e-3)


def test_planner_fails_with_a_reason_when_boxed_in(ik, planner):
    # a wall of points all around the target above the corridor: no way in
    g = np.arange(-0.3, 0.3, 0.01)
    xx, yy = np.meshgrid(g, g)
    roof = np.stack([0.55 + xx.ravel(), yy.ravel(), np.full(xx.size, 0.28)], 1)
    roof = roof[np.hypot(roof[:, 0] - 0.55, roof[:, 1]) > 0.0]
    q0 = ik.solve([0.5, -0.2, 0.4], DOWN, franka.Q_READY)
    with pytest.raises(PlanError, match="no collision-free path"):
        planner.plan(q0, [0.55, 0.0, 0.05], DOWN, ignore_collisions=False, cloud=roof)


def test_safety_rejects_bad_targets():
    cfg = safety.SafetyConfig(max_translation_m=0.3, max_rotation_deg=90)
    here = np.array([0.5, 0.0, 0.3])
    safety.check_target([0.55, 0.05, 0.25], DOWN, here, DOWN, cfg)  # fine
    cases = {
        "NaN": ([np.nan, 0, 0.3], DOWN),
        "outside the workspace": ([1.2, 0, 0.3], DOWN),
        "translation jump": ([0.5, 0.0, 0.3 + 0.31 - 0.3 + 0.3], DOWN),
        "rotation jump": ([0.5, 0.0, 0.3], Rotation.from_euler("xyz", [180, 0, 100], degrees=True).as_quat()),
        "quaternion norm": ([0.5, 0.0, 0.3], [0, 0, 0, 2.0]),
        "below the table": ([0.5, 0.0, -0.02], DOWN),
    }
    for reason, (p, q) in cases.items():
        with pytest.raises(safety.SafetyError, match=reason):
            safety.check_target(p, q, here, DOWN, cfg)
    bad = np.tile(franka.Q_READY, (3, 1))
    bad[1, 3] = 0.5  # joint 4 must stay below -0.0698
    with pytest.raises(safety.SafetyError, match="limits of panda_joint4"):
        safety.check_trajectory(bad, np.zeros((3, 7)))


def test_gripper_goal_and_grasp_detection():
    t, pos = gripper.command(False, 0.04)
    assert pos.tolist() == [[0.0, 0.0]] and t[0] == pytest.approx(0.04 / (franka.FINGER_SPEED_MPS * 0.9))
    assert gripper.grasped(np.array([0.02, 0.02]), np.zeros(2))  # stopped on a 4 cm block
    assert not gripper.grasped(np.array([0.0005, 0.0005]), np.zeros(2))  # closed on nothing
    assert not gripper.grasped(np.array([0.02, 0.02]), np.array([0.01, 0.01]))  # still moving


def test_held_object_is_carried_around_obstacles(ik, planner):
    """Points between closed fingers move with the hand: a low wall that only the held object
    would hit forces a detour, while the empty hand goes straight over it."""
    q0 = ik.solve([0.5, -0.2, 0.1], DOWN, franka.Q_READY)
    T = ik.tool_pose(q0)
    g = np.arange(-0.02, 0.021, 0.01)
    lx, ly, lz = np.meshgrid(g, g, np.arange(-0.02, 0.046, 0.01))
    held = np.stack([lx.ravel(), ly.ravel(), lz.ravel()], 1) @ T[:3, :3].T + T[:3, 3]
    wx, wy, wz = np.meshgrid(np.arange(0.4, 0.61, 0.01), [0.0, 0.01], np.arange(0.0, 0.091, 0.01))
    wall = np.stack([wx.ravel(), wy.ravel(), wz.ravel()], 1)
    goal = [0.5, 0.2, 0.1]
    local = (held - T[:3, 3]) @ T[:3, :3]
    from rvt_ros.control.collision import ObstacleCloud

    wall_obs = ObstacleCloud(wall)

    def held_clearance(traj):
        return min(wall_obs.nearest_m(local @ Tq[:3, :3].T + Tq[:3, 3]) for Tq in (ik.tool_pose(q) for q in traj.positions))

    empty = planner.plan(q0, goal, DOWN, ignore_collisions=False, cloud=wall, finger_m=0.04)
    assert held_clearance(empty.trajectory) < 0.01  # the empty hand's path would drag the object through
    carrying = planner.plan(q0, goal, DOWN, ignore_collisions=False, cloud=np.vstack([held, wall]), finger_m=0.02)
    assert held_clearance(carrying.trajectory) >= 0.01
    assert carrying.kind != empty.kind


def test_bench_control_writes_its_table(tmp_path):
    import json

    from rvt_ros.ros.benchmarks import control as bench

    assert bench.main(["--out", str(tmp_path), "--poses", "20", "--grasps", "10", "--configurations", "200", "--plans", "3", "--actions", "2", "--no-ros"]) == 0
    data = json.loads((tmp_path / "control.json").read_text())
    solvers = {r["solver"] for r in data["ik"]}
    assert "PandaIK (pinocchio DLS)" in solvers and any("pybullet" in s for s in solvers)
    assert all(0.0 <= r["success"] <= 1.0 for r in data["ik"])
    assert {r["plan"] for r in data["planning"]} == {"straight", "collision-checked"}
    assert data["latency"][0]["n"] >= 1
    # the IK's check against pybullet's contacts: each configuration counted once, both kinds occur,
    # the IK's check agrees with pybullet, and a 1 cm clearance refuses more
    exact, safe = data["self_collision"]
    assert exact["mesh_free"] + exact["mesh_contacts"] == 200 and 0 < exact["mesh_free"] < 200
    assert exact["false_alarms"] == 0 and exact["missed"] == 0
    assert safe["missed"] == 0 and safe["false_alarms"] > 0


def test_the_arm_where_the_cloud_saw_it_is_not_an_obstacle(ik, planner):
    """A cloud sensed before the arm moved shows the arm at its old joints: those points go too."""
    q_old = franka.Q_READY
    q_now = ik.solve([0.5, 0.25, 0.15], DOWN, franka.Q_READY)
    A, B, R = ik.capsules(q_old)
    rng = np.random.default_rng(0)
    pts = []
    for a, b, r in zip(A, B, R):  # points on the capsules' surfaces
        t = rng.uniform(0, 1, (200, 1))
        d = rng.normal(size=(200, 3))
        pts.append(a + t * (b - a) + r * d / np.linalg.norm(d, axis=1, keepdims=True))
    arm_points = np.vstack(pts)
    arm_points = arm_points[arm_points[:, 2] > 0.02]
    target = ([0.6, -0.2, 0.1], DOWN)
    stale = planner.obstacles(arm_points, q_now, 0.04, *target)
    assert len(stale) > 100  # without the old joints the old arm is an obstacle
    assert len(planner.obstacles(arm_points, q_now, 0.04, *target, cloud_q=q_old)) == 0


def test_obstacle_queries_match_brute_force(ik):
    """The voxel filter keeps each voxel's first point; a whole trajectory's clearance in one query
    equals the smallest per-configuration clearance; a bounded query is exact below its bound."""
    from rvt_ros.control.collision import ObstacleCloud, point_capsule_distance

    rng = np.random.default_rng(3)
    points = rng.uniform([0.2, -0.4, 0.0], [0.8, 0.4, 0.6], (4000, 3))
    obs = ObstacleCloud(points, voxel_m=0.05)
    keys = [tuple(k) for k in np.floor(points / 0.05).astype(int)]
    firsts = sorted({k: i for i, k in reversed(list(enumerate(keys)))}.values())
    assert np.array_equal(obs.points, points[firsts])

    qs = [ik.q_min + rng.uniform(0.2, 0.8, 7) * (ik.q_max - ik.q_min) for _ in range(12)]
    caps = [ik.capsules(q, 0.04) for q in qs]
    A, B, R = np.stack([c[0] for c in caps]), np.stack([c[1] for c in caps]), caps[0][2]
    one_by_one = [obs.clearance_m(a, b, R, MotionPlanner._MOVING) for a, b in zip(A, B)]
    assert obs.clearance_m(A, B, R, MotionPlanner._MOVING) == pytest.approx(min(one_by_one))
    # the sphere chains are conservative: never more clearance than the exact capsule distance
    exact = [point_capsule_distance(obs.points, a, b, R)[:, MotionPlanner._MOVING].min() for a, b in zip(A, B)]
    assert all(c <= e + 1e-9 for c, e in zip(one_by_one, exact))
    for bound in (min(one_by_one) + 0.01, min(one_by_one) - 0.01):
        bounded = obs.clearance_m(A, B, R, MotionPlanner._MOVING, up_to_m=bound)
        assert bounded == pytest.approx(min(one_by_one)) if min(one_by_one) <= bound else bounded > bound
    assert obs.nearest_m(points[:5] + 0.3, up_to_m=1e-4) == np.inf
