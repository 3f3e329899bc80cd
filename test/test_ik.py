"""PandaIK: FK against pybullet, IK success on reachable and top-down poses, limits, nearest-to-seed,
errors with reasons, self-collision against pybullet's mesh contacts, and the capsules."""
from __future__ import annotations

import numpy as np
import pybullet as pb
import pytest
from scipy.spatial.transform import Rotation

from rvt_ros.control import collision
from rvt_ros.control.ik import IKError, PandaIK
from rvt_ros.control.self_collision import PYBULLET_CONTACT_M
from rvt_ros.core import franka


@pytest.fixture(scope="module")
def ik():
    return PandaIK()


@pytest.fixture(scope="module")
def bullet():
    """A DIRECT pybullet world with the Panda; returns (client, body, arm joint ids, finger ids, link names)."""
    cid = pb.connect(pb.DIRECT)
    body = pb.loadURDF(str(franka.urdf_path()), useFixedBase=True, flags=pb.URDF_USE_SELF_COLLISION, physicsClientId=cid)
    infos = [pb.getJointInfo(body, j, physicsClientId=cid) for j in range(pb.getNumJoints(body, physicsClientId=cid))]
    arm = [i[0] for n in franka.ARM_JOINTS for i in infos if i[1].decode() == n]
    fingers = [i[0] for n in franka.FINGER_JOINTS for i in infos if i[1].decode() == n]
    links = {-1: franka.BASE_FRAME, **{i[0]: i[12].decode() for i in infos}}
    yield cid, body, arm, fingers, links
    pb.disconnect(cid)


def _set(bullet, q, finger_m=0.04):
    cid, body, arm, fingers, _ = bullet
    for j, v in zip(arm, q):
        pb.resetJointState(body, j, float(v), physicsClientId=cid)
    for j in fingers:
        pb.resetJointState(body, j, finger_m, physicsClientId=cid)


def _reachable_poses(ik, n, seed):
    """FK of random self-collision-free configurations inside the IK's limits (the Franka limits
    less its margin): (q, position, quaternion)."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        q = rng.uniform(ik.q_min, ik.q_max)
        if not ik.self_colliding(q):
            out.append((q, *ik.forward(q)))
    return out


def test_forward_matches_pybullet_grasptarget(ik, bullet):
    cid, body, _, _, links = bullet
    tool = next(i for i, n in links.items() if n == franka.TOOL_FRAME)
    rng = np.random.default_rng(0)
    for _ in range(200):
        q = rng.uniform(franka.Q_MIN, franka.Q_MAX)
        _set(bullet, q)
        state = pb.getLinkState(body, tool, computeForwardKinematics=True, physicsClientId=cid)
        pos, quat = ik.forward(q)
        assert np.allclose(pos, state[4], atol=1e-6)
        # q and -q are the same rotation
        assert min(np.abs(quat - state[5]).max(), np.abs(quat + state[5]).max()) < 1e-6


def test_ik_solves_random_reachable_poses(ik):
    poses = _reachable_poses(ik, 300, seed=1)
    solved = 0
    for _, pos, quat in poses:
        try:
            q = ik.solve(pos, quat, franka.Q_READY)
        except IKError:
            continue
        solved += 1
        assert franka.within_limits(q)
        dp, dr = ik.pose_error(q, pos, quat)
        assert dp < 1e-4 and dr < 0.05
    assert solved / len(poses) >= 0.98, f"solved {solved}/{len(poses)}"


def test_ik_solves_every_top_down_tabletop_grasp(ik):
    rng = np.random.default_rng(2)
    for _ in range(300):
        pos = np.array([rng.uniform(0.3, 0.75), rng.uniform(-0.3, 0.3), rng.uniform(0.005, 0.25)])
        quat = Rotation.from_euler("xyz", [180.0, 0.0, rng.uniform(-180, 180)], degrees=True).as_quat()
        q = ik.solve(pos, quat, franka.Q_READY)  # raises (fails the test) if unsolved
        dp, dr = ik.pose_error(q, pos, quat)
        assert dp < 1e-4 and dr < 0.05
        assert not ik.self_colliding(q)


def test_ik_returns_the_solution_nearest_the_seed(ik):
    rng = np.random.default_rng(3)
    for q_true, pos, quat in _reachable_poses(ik, 50, seed=4):
        seed = np.clip(q_true + rng.normal(0.0, 0.05, 7), franka.Q_MIN, franka.Q_MAX)
        q = ik.solve(pos, quat, seed)
        # the redundant joint may slide a little along the self-motion, but no branch flip (> 1 rad)
        assert np.max(np.abs(q - q_true)) < 0.5


def test_far_targets_start_from_the_library_and_stop_soon_after_a_solution():
    """Seeded far away (Q_READY), every target is solved, the library's configurations are in the
    limits and free of self-collision, and at most search_after_first descents follow the first
    solution (the search for alternatives set the 99th percentile of the solve time)."""
    ik = PandaIK()
    assert ik._library is None  # drawn when first needed
    library_q = ik.library[0]
    assert len(library_q) == 4096
    assert all(np.all(q >= ik.q_min) and np.all(q <= ik.q_max) and not ik.self_colliding(q) for q in library_q)
    descents = []
    descend = ik._descend
    ik._descend = lambda *args: descents.append(r := descend(*args)) or r
    solved = 0
    for _, pos, quat in _reachable_poses(ik, 60, seed=8):
        descents.clear()
        try:
            q = ik.solve(pos, quat, franka.Q_READY)
        except IKError:
            continue
        solved += ik.pose_error(q, pos, quat)[0] < 1e-4
        first = next(i for i, (qd, ok) in enumerate(descents) if ok and not ik.self_colliding(qd))
        assert len(descents) - 1 - first <= ik.search_after_first
    assert solved >= 59


def test_stalled_restarts_are_given_up_without_losing_a_target(monkeypatch):
    """Restarts that stall are cut short: far targets cost fewer DLS iterations, and every target the
    full search solves is still solved (a full second pass runs when the shortcut finds nothing)."""
    import rvt_ros.control.ik as ik_module

    iterations = [0]
    jacobians = ik_module.pin.computeJointJacobians
    monkeypatch.setattr(ik_module.pin, "computeJointJacobians", lambda *a: iterations.__setitem__(0, iterations[0] + 1) or jacobians(*a))
    poses = _reachable_poses(PandaIK(), 60, seed=9)
    solved, cost = {}, {}
    for name, ik in (("full", PandaIK(stall_window=0)), ("shortcut", PandaIK())):
        ik.library  # drawn before counting
        iterations[0], solved[name] = 0, 0
        for _, pos, quat in poses:
            try:
                q = ik.solve(pos, quat, franka.Q_READY)
            except IKError:
                continue
            solved[name] += ik.pose_error(q, pos, quat)[0] < 1e-4
        cost[name] = iterations[0]
    assert solved["shortcut"] >= solved["full"] >= 59
    assert cost["shortcut"] < 0.9 * cost["full"]


def test_ik_answers_do_not_depend_on_earlier_calls(ik):
    # far from the seed, so the seeded descent fails and the random restarts decide the answer
    poses = _reachable_poses(ik, 12, seed=6)
    first = [ik.solve(pos, quat, franka.Q_MIN + 0.1) for _, pos, quat in poses]
    again = [ik.solve(pos, quat, franka.Q_MIN + 0.1) for _, pos, quat in reversed(poses)][::-1]
    for a, b in zip(first, again):
        assert np.array_equal(a, b)


def test_ik_errors_have_reasons(ik):
    down = Rotation.from_euler("xyz", [180, 0, 0], degrees=True).as_quat()
    with pytest.raises(IKError, match="unreachable"):
        ik.solve([2.0, 0.0, 0.3], down, franka.Q_READY)
    with pytest.raises(IKError, match="NaN"):
        ik.solve([np.nan, 0.0, 0.3], down, franka.Q_READY)
    with pytest.raises(IKError, match="zero length"):
        ik.solve([0.5, 0.0, 0.3], [0, 0, 0, 0], franka.Q_READY)


def test_self_collision_is_pybullets_contact_between_the_collision_hulls(ik, bullet):
    """Each checked pair's hull distance is pybullet's closest distance + its 2 mm of collision
    margins, the pairs are those two or more links apart, and a configuration is refused exactly
    when pybullet shows two of those links in contact (fingers half open, then open)."""
    cid, body, _, _, links = bullet
    check = ik.self_collision_check
    ids = {name: i for i, name in links.items()}
    assert ("panda_link5", "panda_link7") in check.pairs and ("panda_link5", "panda_hand") in check.pairs
    assert not {("panda_link6", "panda_link7"), ("panda_link7", "panda_hand"), ("panda_leftfinger", "panda_rightfinger")} & set(check.pairs)
    assert len(check.pairs) == 44 and not ik.self_colliding(franka.Q_READY)
    rng = np.random.default_rng(5)
    contacts = 0
    for k in range(300):
        q, finger_m = rng.uniform(franka.Q_MIN, franka.Q_MAX), (0.02 if k % 2 else franka.FINGER_MAX_M)
        _set(bullet, q, finger_m)
        bullet_m = np.array([min((c[8] for c in pb.getClosestPoints(body, body, 0.3, ids[a], ids[b], physicsClientId=cid)), default=np.inf)
                             for a, b in check.pairs])
        ours = check.clearances_m(q, finger_m)
        near = bullet_m < 0.3
        assert np.allclose(ours[near], bullet_m[near] + PYBULLET_CONTACT_M, atol=1e-4)
        assert ik.self_colliding(q, finger_m) == bool(np.min(bullet_m) < 0.0)
        contacts += bool(np.min(bullet_m) < 0.0)
    assert 10 <= contacts <= 150  # the sample holds both kinds


def test_points_near_robot_marks_the_arm_only(ik):
    A, B, R = ik.capsules(franka.Q_READY)
    hand = ik.link_poses(franka.Q_READY)["panda_hand"][:3, 3]
    pts = np.array([hand, [0.0, 0.0, 0.2], [0.6, 0.4, 0.02], [0.8, -0.3, 0.3]])
    near = collision.points_near_robot(pts, A, B, R, margin_m=0.02)
    assert near.tolist() == [True, True, False, False]
