"""`rvt-ros bench control`: IK, path planning and executor latency.

- IK: PandaIK against pybullet's calculateInverseKinematics on the same targets: random reachable
  poses (FK of random in-limit, self-collision-free configurations) and top-down tabletop grasps,
  all seeded from the ready pose. Success = tool within 1 mm and 1 degree of the target with every
  joint inside the real Franka limits. pybullet runs plain (100 iterations, residual 1e-5) and in
  its null-space mode with the real limits, ranges and the ready pose as rest pose.
  Targets: PandaIK >= 99.5% on the random poses, 100% on the grasps, median solve <= 1 ms, 99th
  percentile <= 5 ms.
- Self-collision: the IK's check (distances between the links' collision hulls, see
  rvt_ros.control.self_collision), and the same with a safety clearance (--safety-clearance-m),
  against pybullet's own contacts (pybullet_data franka_panda, links two or more apart in the
  chain) on random in-limit configurations, fingers open: mesh-free configurations called colliding
  (false alarms; target < 0.5 %) and mesh contacts missed (target: none), and the time of a check.
- Planning: MotionPlanner.plan wall time for straight moves and for collision-checked moves
  against a synthetic tabletop cloud (table plus blocks).
- Executor latency: sim_node + executor_node as real processes; wall time from publishing an
  /rvt/action to receiving its first arm trajectory message (--no-ros skips it), and the
  library's own action() -> first ArmGoal time.

    rvt-ros bench control [--out DIR] [--poses 1000] [--grasps 500] [--target-seed 0] [--configurations 1000] [--plans 30] [--actions 8] [--no-ros]
"""
from __future__ import annotations

import json
import statistics
import threading
import time
from dataclasses import dataclass, field

import numpy as np
import pybullet as pb
from scipy.spatial.transform import Rotation
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory

from rvt_ros import report
from rvt_ros.control.executor import ArmGoal, Executor
from rvt_ros.control.ik import IKError, PandaIK
from rvt_ros.control.planner import MotionPlanner, PlanError
from rvt_ros.control.self_collision import SelfCollision
from rvt_ros.core import franka, topics
from rvt_ros.ros.launcher import Launcher
from rvt_ros.ros.qos import RELIABLE, latched
from rvt_ros.ros.tools import AllSubscribersMatched, ros_client

POS_TOL_M, ROT_TOL_DEG = 1e-3, 1.0


def random_reachable(ik: PandaIK, n: int, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        q = rng.uniform(franka.Q_MIN, franka.Q_MAX)
        if not ik.self_colliding(q):
            out.append(ik.forward(q))
    return out


def top_down_grasps(n: int, seed: int = 1) -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        p = np.array([rng.uniform(0.3, 0.75), rng.uniform(-0.3, 0.3), rng.uniform(0.005, 0.25)])
        out.append((p, Rotation.from_euler("xyz", [180.0, 0.0, rng.uniform(-180, 180)], degrees=True).as_quat()))
    return out


def _ok(ik: PandaIK, q, pos, quat) -> bool:
    if q is None or not franka.within_limits(q):
        return False
    dp, dr = ik.pose_error(q, pos, quat)
    return dp < POS_TOL_M and dr < ROT_TOL_DEG


def bench_pandaik(ik: PandaIK, targets) -> dict:
    times, ok = [], 0
    for pos, quat in targets:
        t = time.perf_counter()
        try:
            q = ik.solve(pos, quat, franka.Q_READY)
        except IKError:
            q = None
        times.append(time.perf_counter() - t)
        ok += _ok(ik, q, pos, quat)
    return {"success": ok / len(targets), "median_ms": 1e3 * statistics.median(times), "p95_ms": 1e3 * float(np.percentile(times, 95)),
            "p99_ms": 1e3 * float(np.percentile(times, 99))}


def bench_pybullet(ik: PandaIK, targets, null_space: bool = False) -> dict:
    """null_space: pass the real limits, ranges and rest pose (pybullet's null-space IK mode)."""
    cid = pb.connect(pb.DIRECT)
    try:
        body = pb.loadURDF(str(franka.urdf_path()), useFixedBase=True, physicsClientId=cid)
        infos = [pb.getJointInfo(body, j, physicsClientId=cid) for j in range(pb.getNumJoints(body, physicsClientId=cid))]
        names = [i[1].decode() for i in infos]
        tool = next(i[0] for i in infos if i[12].decode() == franka.TOOL_FRAME)
        movable = [i[0] for i in infos if i[2] != pb.JOINT_FIXED]  # IK returns one value per movable joint
        arm_idx = [movable.index(names.index(n)) for n in franka.ARM_JOINTS]
        lower = [franka.Q_MIN[franka.ARM_JOINTS.index(names[j])] if names[j] in franka.ARM_JOINTS else 0.0 for j in movable]
        upper = [franka.Q_MAX[franka.ARM_JOINTS.index(names[j])] if names[j] in franka.ARM_JOINTS else 0.04 for j in movable]
        ranges = [u - l for l, u in zip(lower, upper)]
        rest = [franka.Q_READY[franka.ARM_JOINTS.index(names[j])] if names[j] in franka.ARM_JOINTS else 0.04 for j in movable]
        times, ok = [], 0
        for pos, quat in targets:
            for j, n in enumerate(franka.ARM_JOINTS):
                pb.resetJointState(body, names.index(n), franka.Q_READY[j], physicsClientId=cid)
            t = time.perf_counter()
            extra = dict(lowerLimits=lower, upperLimits=upper, jointRanges=ranges, restPoses=rest) if null_space else {}
            sol = pb.calculateInverseKinematics(
                body, tool, pos.tolist(), quat.tolist(), maxNumIterations=100, residualThreshold=1e-5, physicsClientId=cid, **extra
            )
            times.append(time.perf_counter() - t)
            q = np.array([sol[i] for i in arm_idx])
            ok += _ok(ik, q, pos, quat)
    finally:
        pb.disconnect(cid)
    return {"success": ok / len(targets), "median_ms": 1e3 * statistics.median(times), "p95_ms": 1e3 * float(np.percentile(times, 95)),
            "p99_ms": 1e3 * float(np.percentile(times, 99))}


def tabletop_cloud(rng) -> np.ndarray:
    tx, ty = np.meshgrid(np.arange(0.2, 0.85, 0.01), np.arange(-0.35, 0.35, 0.01))
    parts = [np.stack([tx.ravel(), ty.ravel(), np.zeros(tx.size)], 1)]
    for _ in range(4):
        c = np.array([rng.uniform(0.35, 0.7), rng.uniform(-0.25, 0.25)])
        h = rng.uniform(0.05, 0.2)
        g = np.arange(-0.025, 0.026, 0.01)
        x, y, z = np.meshgrid(c[0] + g, c[1] + g, np.arange(0.0, h + 1e-9, 0.01))
        parts.append(np.stack([x.ravel(), y.ravel(), z.ravel()], 1))
    return np.vstack(parts)


def bench_self_collision(checks: list[SelfCollision], n: int, seed: int = 3) -> list[dict]:
    """n random in-limit configurations: pybullet's mesh contacts (penetration > 0, links two or more
    apart in the chain) against each check's colliding(), one row per check."""
    cid = pb.connect(pb.DIRECT)
    try:
        body = pb.loadURDF(str(franka.urdf_path()), useFixedBase=True, flags=pb.URDF_USE_SELF_COLLISION, physicsClientId=cid)
        infos = [pb.getJointInfo(body, j, physicsClientId=cid) for j in range(pb.getNumJoints(body, physicsClientId=cid))]
        arm = [i[0] for name in franka.ARM_JOINTS for i in infos if i[1].decode() == name]
        fingers = [i[0] for name in franka.FINGER_JOINTS for i in infos if i[1].decode() == name]
        # place along the chain, counting only links with collision geometry (panda_link8 has none,
        # so the hand follows link7); the two fingers share a place (their meshes always overlap)
        depth = {-1: 0}
        for i in infos:
            depth[i[0]] = depth[i[16]] + bool(pb.getCollisionShapeData(body, i[0], physicsClientId=cid))
        rng = np.random.default_rng(seed)
        touching, called = [], [[] for _ in checks]
        for _ in range(n):
            q = rng.uniform(franka.Q_MIN, franka.Q_MAX)
            for j, v in zip(arm, q):
                pb.resetJointState(body, j, float(v), physicsClientId=cid)
            for j in fingers:
                pb.resetJointState(body, j, franka.FINGER_MAX_M, physicsClientId=cid)
            pb.performCollisionDetection(physicsClientId=cid)
            touching.append(any(c[8] < 0.0 and abs(depth[c[3]] - depth[c[4]]) >= 2 for c in pb.getContactPoints(body, body, physicsClientId=cid)))
            for calls, check in zip(called, checks):
                calls.append(check.colliding(q, franka.FINGER_MAX_M))
    finally:
        pb.disconnect(cid)
    touching = np.array(touching)
    rows = []
    for check, calls in zip(checks, called):
        calls = np.array(calls)
        start = time.perf_counter()
        for q in franka.Q_READY + np.zeros((200, 7)):
            check.colliding(q)
        rows.append({"model": f"collision hulls, clearance {check.min_clearance_m * 1e3:.0f} mm", "configurations": n,
                     "mesh_free": int((~touching).sum()), "false_alarms": int((calls & ~touching).sum()),
                     "false_alarm_pct": 100.0 * (calls & ~touching).sum() / max(1, (~touching).sum()),
                     "mesh_contacts": int(touching.sum()), "missed": int((touching & ~calls).sum()),
                     "check_us": (time.perf_counter() - start) / 200 * 1e6})
    return rows


def bench_planning(ik: PandaIK, n: int) -> list[dict]:
    planner = MotionPlanner(ik)
    rng = np.random.default_rng(3)
    targets = top_down_grasps(n, seed=4)
    planner.plan(franka.Q_READY, *targets[0])  # warm-up (imports)
    rows = []
    for mode in ("straight", "collision-checked"):
        times, kinds, failed = [], {}, 0
        for pos, quat in targets:
            cloud = tabletop_cloud(rng) if mode != "straight" else None
            t = time.perf_counter()
            try:
                plan = planner.plan(franka.Q_READY, pos, quat, ignore_collisions=mode == "straight", cloud=cloud)
                kinds[plan.kind] = kinds.get(plan.kind, 0) + 1
            except PlanError:
                failed += 1
            times.append(time.perf_counter() - t)
        rows.append({
            "plan": mode, "n": n, "median_ms": 1e3 * statistics.median(times), "p95_ms": 1e3 * float(np.percentile(times, 95)),
            "failed": failed, "kinds": ", ".join(f"{k}: {v}" for k, v in sorted(kinds.items())),
        })
    return rows


def bench_library_latency(n: int) -> dict:

    ex = Executor()
    ex.joint_state(list(franka.ARM_JOINTS), franka.Q_READY, [])
    times = []
    for k, (pos, quat) in enumerate(top_down_grasps(n + 1, seed=5)):
        msg = {"id": f"b{k}", "stamp": 0, "position": pos.tolist(), "quaternion": quat.tolist(), "gripper_open": True, "ignore_collisions": True}
        t = time.perf_counter()
        outs = ex.action(json.dumps(msg), 0.0)
        dt = time.perf_counter() - t
        ex.active = None  # not executed: each action starts from the ready pose
        if k and any(isinstance(o, ArmGoal) for o in outs):
            times.append(dt)
    return {"path": "Executor.action -> ArmGoal (library)", "n": len(times), "median_ms": 1e3 * statistics.median(times), "max_ms": 1e3 * max(times)}


def bench_ros_latency(n: int) -> dict:
    """sim_node + executor_node processes; action publish -> first arm trajectory message (wall)."""


    def wait(pred, timeout):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if pred():
                return True
            time.sleep(0.005)
        return False

    graph = {"nodes": [{"name": "sim_node"}, {"name": "executor_node"}]}
    first_traj: list[float] = []
    statuses: list[dict] = []
    lat = []
    with Launcher(graph, output="log") as launch, launch.joined(), ros_client("bench_control") as (node, ex):
        node.create_subscription(JointTrajectory, topics.ARM_TRAJECTORY, lambda m: first_traj.append(time.perf_counter()), RELIABLE)
        # deep: every status of an action counts, not just the last
        node.create_subscription(String, topics.EXECUTOR_STATUS, lambda m: statuses.append(json.loads(m.data)), latched(50))
        pub = node.create_publisher(String, topics.ACTION, RELIABLE)
        threading.Thread(target=ex.spin, daemon=True).start()
        matched = AllSubscribersMatched(node, pub)
        if not wait(lambda: any("ready" in s["reason"] for s in statuses) and matched(), 120):
            raise RuntimeError(f"sim/executor did not come up; logs in {launch.log_dir}")
        down = Rotation.from_euler("xyz", [180, 0, 0], degrees=True).as_quat().tolist()
        goals = [[0.45, -0.15, 0.2], [0.5, 0.15, 0.25]]
        for k in range(n):
            aid = f"lat{k}"
            before = len(first_traj)
            msg = {"id": aid, "stamp": 0, "position": goals[k % 2], "quaternion": down, "gripper_open": True, "ignore_collisions": True}
            t0 = time.perf_counter()
            pub.publish(String(data=json.dumps(msg)))
            if wait(lambda: len(first_traj) > before or any(s["id"] == aid and s["state"] == "failed" for s in statuses), 30):
                if len(first_traj) > before:
                    lat.append(first_traj[before] - t0)
            wait(lambda: any(s["id"] == aid and s["state"] in ("succeeded", "failed") for s in statuses), 60)
            final = [s for s in statuses if s["id"] == aid]
            if final and final[-1]["state"] == "failed":
                print(f"bench: action {aid} failed: {final[-1]['reason']}")
    if not lat:
        return {"path": "/rvt/action -> arm JointTrajectory (ROS)", "n": 0, "median_ms": float("nan"), "max_ms": float("nan")}
    return {"path": "/rvt/action -> arm JointTrajectory (ROS)", "n": len(lat), "median_ms": 1e3 * statistics.median(lat), "max_ms": 1e3 * max(lat)}


@dataclass
class ControlBenchConfig(report.BenchConfig):
    poses: int = field(default=1000, metadata={"help": "random reachable IK targets"})
    grasps: int = field(default=500, metadata={"help": "top-down grasp IK targets"})
    target_seed: int = field(default=0, metadata={"help": "seed of the random IK targets (the grasps use seed + 1); the IK was tuned on 0 and 11, so another seed measures it on targets nobody tuned against"})
    configurations: int = field(default=1000, metadata={"help": "random configurations for the self-collision model against the meshes"})
    safety_clearance_m: float = field(default=0.01, metadata={"help": "a second self-collision check with this hull clearance, to show what a safety margin refuses"})
    plans: int = field(default=30, metadata={"help": "planned moves per kind"})
    actions: int = field(default=8, metadata={"help": "actions for the executor latency"})
    no_ros: bool = field(default=False, metadata={"help": "skip the sim_node + executor_node latency run"})


def main(argv=None) -> int:
    args = report.parse_bench(ControlBenchConfig, argv, "control", __doc__.split("\n")[0])

    ik = PandaIK()
    sets = {"random reachable": random_reachable(ik, args.poses, args.target_seed), "top-down grasps": top_down_grasps(args.grasps, args.target_seed + 1)}
    ik_rows = []
    for name, targets in sets.items():
        solvers = (
            ("PandaIK (pinocchio DLS)", bench_pandaik),
            ("pybullet calculateInverseKinematics", bench_pybullet),
            ("pybullet calculateInverseKinematics, null-space limits", lambda ik, t: bench_pybullet(ik, t, null_space=True)),
        )
        for solver, fn in solvers:
            r = fn(ik, targets)
            ik_rows.append({"targets": name, "n": len(targets), "solver": solver, **r})
    report.print_table("IK: success (1 mm, 1 deg, real limits) and solve time, seeded from Q_READY", ik_rows)
    collision_rows = bench_self_collision([ik.self_collision_check, SelfCollision(args.safety_clearance_m)], args.configurations)
    report.print_table("Self-collision: the IK's check (and one with a safety clearance) against pybullet's contacts", collision_rows)
    plan_rows = bench_planning(ik, args.plans)
    report.print_table("Path planning (wall)", plan_rows)
    lat_rows = [bench_library_latency(args.actions * 3)]
    if not args.no_ros:
        lat_rows.append(bench_ros_latency(args.actions))
    report.print_table("Executor latency: action received -> first trajectory point", lat_rows)
    path = report.write_json(args.result_path("control"), "control", ik_rows + collision_rows + plan_rows + lat_rows, ik=ik_rows,
                             self_collision=collision_rows, planning=plan_rows, latency=lat_rows)
    print(f"wrote {path}")
    return 0
