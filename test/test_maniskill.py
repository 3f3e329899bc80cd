"""maniskill_node: a ManiSkill3 task behind the pybullet world's topics, in its own environment
(`make install-maniskill`); ManiSkill's own planner, streamed through the controller topics,
solves its scene by ManiSkill's verdict. In CI the environment must be there: no silent skip."""
from __future__ import annotations

import json
import os
import subprocess
import time

import numpy as np
import pytest
from conftest import Rec, wait_for
from geometry_msgs.msg import PoseArray, PoseStamped
from PIL import Image
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, JointState
from sensor_msgs.msg import Image as ImageMessage
from std_msgs.msg import String
from std_srvs.srv import Trigger
from test_demo import run_demo
from test_sim_node import trajectory, wait_subscribed
from trajectory_msgs.msg import JointTrajectory

from rvt_ros.core import franka, schemas, topics
from rvt_ros.core.environments import environment_env, environment_python
from rvt_ros.core.images import decode_image
from rvt_ros.core.transforms import pose_message_matrix
from rvt_ros.ros.common import stamp_to_sec
from rvt_ros.ros.env import node_env
from rvt_ros.ros.launcher import Launcher
from rvt_ros.ros.qos import LATCHED, RELIABLE
from rvt_ros.sim.camera import CAMERA_NAMES
from rvt_ros.sim.maniskill import TASKS
from rvt_ros.sim.maniskill_planner import OPEN_ABOVE_M, REST_RAD, PlannedMotion

TASK, SEED = "pick_cube", 3  # a training-range scene: no result is reported from it
STARTUP_S = 120.0


@pytest.fixture
def maniskill_python():
    try:
        return environment_python("maniskill")
    except ValueError as e:
        if os.environ.get("CI"):
            pytest.fail(f"CI installs the ManiSkill environment: {e}")
        pytest.skip(str(e))


def planned(python: str, tmp_path, task: str, seed: int) -> PlannedMotion:
    """ManiSkill's planner solution for (task, seed), computed in the ManiSkill environment."""
    out = tmp_path / f"{task}_{seed}.npz"
    subprocess.run([python, "-m", "rvt_ros.sim.maniskill_planner", "--task", task, "--seed", str(seed), "--out", str(out)],
                   env=environment_env(node_env(), python), check=True, timeout=300)
    return PlannedMotion.load(out)


def test_world_topics_match_the_contract_and_the_planner_solves_through_them(maniskill_python, ros_env, ros_client, tmp_path):
    motion = planned(maniskill_python, tmp_path, TASK, SEED)
    assert motion.planner_success
    profile = {"nodes": [{"name": "maniskill_node", "environment": "maniskill", "parameters": {"task": TASK, "seed": SEED}}]}
    with Launcher(profile, output="log", log_dir=tmp_path / "launch") as launch:
        joints = Rec(ros_client, JointState, topics.JOINT_STATES)
        clock = Rec(ros_client, Clock, topics.CLOCK)
        poses = Rec(ros_client, PoseArray, topics.OBJECT_POSES)
        episode = Rec(ros_client, String, topics.EPISODE, LATCHED, parse=lambda m: schemas.parse("sim_episode", m.data))
        events = Rec(ros_client, String, topics.CONTROLLER_EVENTS)
        camera_reports = Rec(ros_client, String, topics.CAMERA_STATUS, LATCHED, parse=lambda m: schemas.parse("camera_status", m.data))
        cams = {(n, kind): Rec(ros_client, typ, topics.camera_topic(n, kind), LATCHED if kind in ("camera_info", "pose") else None)
                for n in CAMERA_NAMES
                for kind, typ in (("color", ImageMessage), ("depth", ImageMessage), ("camera_info", CameraInfo), ("pose", PoseStamped))}
        wait_for(lambda: episode.last() is not None and len(joints.all()) > 10, STARTUP_S,
                 what=f"maniskill_node up; log:\n{launch.log('maniskill_node')[-3000:]}")

        # /sim/episode: the task's command, ManiSkill's verdict
        ep = episode.last()
        assert (ep["task"], ep["seed"], ep["success"]) == (TASK, SEED, False)
        assert ep["description"] and ep["info"]["env_id"] == "PickCube-v1"

        # /joint_states: the Panda's nine joints in panda_link0, one stamp with /clock, at about 100 Hz of sim time
        n0, t0 = len(joints.all()), time.monotonic()
        time.sleep(3.0)
        rate = (len(joints.all()) - n0) / (time.monotonic() - t0)
        js = joints.last()
        assert tuple(js.name) == franka.ARM_JOINTS + franka.FINGER_JOINTS and js.header.frame_id == franka.BASE_FRAME
        assert rate > 50, f"/joint_states at {rate:.0f} Hz"
        stamps = [stamp_to_sec(m.header.stamp) for m in joints.all()[-50:]]
        assert np.allclose(np.diff(stamps), 0.01, atol=1e-6)  # one message per control step of 10 ms
        assert stamp_to_sec(clock.last().clock) >= stamps[0]

        # /sim/object_poses: one pose per /sim/episode body, in panda_link0; the cube rests on the table
        pa = poses.last()
        assert pa.header.frame_id == franka.BASE_FRAME and len(pa.poses) == len(ep["bodies"]) == 2
        cube = np.array([pa.poses[0].position.x, pa.poses[0].position.y, pa.poses[0].position.z])
        assert abs(cube[2] - 0.02) < 0.003 and 0.3 < np.linalg.norm(cube[:2]) < 0.9, cube  # a 4 cm cube in reach

        # a frame set on request: every camera's four topics, one stamp, from after the request
        capture = ros_client.create_client(Trigger, topics.CAMERA_CAPTURE)
        assert capture.wait_for_service(timeout_sec=10)
        asked = float(capture.call(Trigger.Request(), timeout_sec=10).message)
        wait_for(lambda: all(r.last() is not None for r in cams.values()), 60, what="a frame set on every camera")
        frame_stamps = set()
        for name in CAMERA_NAMES:
            color, depth = cams[name, "color"].last(), cams[name, "depth"].last()
            info, pose = cams[name, "camera_info"].last(), cams[name, "pose"].last()
            assert (color.encoding, depth.encoding, color.width, color.height) == ("rgb8", "32FC1", 128, 128)
            assert color.header.frame_id == depth.header.frame_id == info.header.frame_id == f"{name}_optical_frame"
            assert pose.header.frame_id == franka.BASE_FRAME
            frame_stamps |= {stamp_to_sec(m.header.stamp) for m in (color, depth, info, pose)}
            if name == "front":  # the calibration is consistent: the table top is the plane z = 0 of panda_link0
                d, K = decode_image(depth), np.array(info.k).reshape(3, 3)
                T = pose_message_matrix(pose.pose)
                rows, cols = np.nonzero(np.isfinite(d))
                z = d[rows, cols]
                points = np.stack([(cols - K[0, 2]) * z / K[0, 0], (rows - K[1, 2]) * z / K[1, 1], z])
                heights = (T[:3, :3] @ points + T[:3, 3:4])[2]
                table = heights[np.abs(heights) < 0.05]
                assert len(table) > 0.3 * d.size and abs(np.median(table)) < 0.005, np.percentile(heights, [5, 50, 95])
        assert len(frame_stamps) == 1 and (frame_stamp := frame_stamps.pop()) >= asked - 1e-9
        report = wait_for(lambda: next((m for m in camera_reports.all() if abs(m["frame_set_stamp"] - frame_stamp) < 1e-6), None), 10,
                          what="the frame set's /cameras/status")
        assert report["trigger"] == "capture" and report["cameras"] == list(CAMERA_NAMES) and report["render_ms"] > 0, report

        # a trajectory beyond the joint limits is refused; the arm does not move
        arm_pub = ros_client.create_publisher(JointTrajectory, topics.ARM_TRAJECTORY, RELIABLE)
        hand_pub = ros_client.create_publisher(JointTrajectory, topics.HAND_TRAJECTORY, RELIABLE)
        wait_subscribed(arm_pub)
        wait_subscribed(hand_pub)
        before = np.array(joints.last().position[:7])
        arm_pub.publish(trajectory(franka.ARM_JOINTS, [(1.0, franka.Q_MAX + 0.5)]))
        wait_for(lambda: any("rejected" in m.data for m in events.all()), 20, what="a rejected trajectory")
        time.sleep(0.5)
        assert np.allclose(np.array(joints.last().position[:7]), before, atol=1e-3)

        # ManiSkill's planner, streamed as one arm and one hand trajectory: ManiSkill says success
        arm, hand = motion.trajectories()
        # one start stamp for both, not "on receipt": the grasp must not depend on when each arrives
        start_s = stamp_to_sec(clock.last().clock) + 1.0
        arm_pub.publish(trajectory(arm["joint_names"], zip(arm["times_s"], arm["positions"]), start_s))
        hand_pub.publish(trajectory(hand["joint_names"], zip(hand["times_s"], hand["positions"]), start_s))
        times = arm["times_s"]
        wait_for(lambda: episode.last()["success"], 60 + 3 * times[-1],
                 what=f"ManiSkill's success; log:\n{launch.log('maniskill_node')[-2000:]}")
        assert sum("accepted" in m.data for m in events.all()) >= 2
        # PickCube's success: the cube within 2.5 cm of the goal, on the poses of the verdict's stamp
        # (they may arrive after /sim/episode, and the cube still moves after it)
        at = next(e["stamp"] for e in episode.all() if e["success"])
        state = wait_for(lambda: next((m for m in poses.all() if abs(stamp_to_sec(m.header.stamp) - at) < 1e-6), None), 10,
                         what=f"/sim/object_poses of the success's stamp {at}")
        cube, goal = ([p.position.x, p.position.y, p.position.z] for p in state.poses)
        assert np.linalg.norm(np.subtract(cube, goal)) <= 0.025
        assert launch.alive("maniskill_node")


def test_demo_in_maniskills_world_writes_its_pictures(maniskill_python, ros_env, tmp_path):
    # an untrained policy: the pictures and the summary of one decision in ManiSkill's world
    out = tmp_path / "demo"
    result = run_demo(ros_env, out, "--profile", "maniskill_demo", "--untrained", "--task", TASK, "--seed", str(SEED), "--timeout", "300")
    log = result.stdout + result.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert (summary["profile"], summary["task"], summary["seed"]) == ("maniskill_demo", TASK, SEED), log
    assert summary["command"] == TASKS[TASK].description and summary["actions"] >= 1
    assert result.returncode == (0 if summary["success"] else 1), log
    sheet = np.asarray(Image.open(out / "frame_set.png"))  # ManiSkill's four cameras
    assert sheet.shape[1] > 1000 and sheet[..., :3].std() > 20
    assert np.asarray(Image.open(summary["step_details"][0]["png"]))[..., :3].std() > 20


@pytest.mark.timeout(600)
def test_a_planned_motion_starts_from_the_robots_state_at_reset(maniskill_python, tmp_path):
    # push_cube's solution closes the gripper with its first action; a motion that began closed
    # would be replayed with the fingers open, and they pass on both sides of the cube
    motion = planned(maniskill_python, tmp_path, "push_cube", SEED)
    assert motion.planner_success
    assert motion.fingers[0] > OPEN_ABOVE_M and motion.fingers[-1] < OPEN_ABOVE_M
    first_move = next(k for k in range(1, len(motion.times_s)) if np.abs(motion.arm[k] - motion.arm[k - 1]).max() >= REST_RAD)
    assert motion.fingers[first_move] < OPEN_ABOVE_M  # closed before the arm moves


def test_a_planned_step_faster_than_the_panda_is_slowed_to_its_limits(maniskill_python, tmp_path):
    # pull_cube seed 19: one of the planner's set-point steps moves joint 2 at 1.76x its speed limit
    motion = planned(maniskill_python, tmp_path, "pull_cube", 19)
    speed = np.abs(np.diff(motion.arm, axis=0)) / np.diff(motion.times_s)[:, None]
    assert motion.planner_success and (speed <= franka.DQ_MAX).all(), (speed / franka.DQ_MAX).max()
    assert len(motion.waypoints()) == 3  # reach behind the cube, lower, pull: no waypoint where a step was slowed


def test_the_planners_copy_plays_what_the_world_replays_so_a_peg_insertion_succeeds(maniskill_python, tmp_path):
    # peg_insertion_side seed 2: the solution plans the insertion from the peg as grasped in its copy;
    # a copy whose gripper closed at once (not as our hand controller closes it) grasped the peg
    # elsewhere, and the world's replay missed the hole
    bags = tmp_path / "bags"
    subprocess.run([maniskill_python, "-m", "rvt_ros.learning.maniskill_demos", "--tasks", "peg_insertion_side", "--episodes", "1",
                    "--seeds", "2", "--max-attempts", "1", "--cameras", "front", "--size", "32", "--out", str(bags)],
                   env=environment_env(node_env(), maniskill_python), check=True, timeout=400)
    stats = json.loads((bags / "maniskill_demos.json").read_text())["tasks"]["peg_insertion_side"]
    assert (stats["attempts"], stats["kept"]) == (1, 1), stats


def test_no_camera_draws_the_wrist_cameras_model_but_its_link_stays_in_the_physics(maniskill_python):
    # panda_wristcam's RealSense model made every PegInsertionSide frame set about 3x slower to render
    script = (
        "import sapien\n"
        "from rvt_ros.sim.maniskill import ManiSkillWorld\n"
        "world = ManiSkillWorld('peg_insertion_side', 0, ('front',), 32, 32)\n"
        "link = world.env.agent.robot.links_map['camera_link']._objs[0]\n"
        "print(link.entity.find_component_by_type(sapien.render.RenderBodyComponent) is None, len(link.collision_shapes) > 0)\n"
    )
    out = subprocess.run([maniskill_python, "-c", script], env=environment_env(node_env(), maniskill_python), check=True,
                         timeout=300, capture_output=True, text=True).stdout.split()
    assert out[-2:] == ["True", "True"], out


def test_the_recorder_in_two_processes_keeps_what_was_asked_and_continues(maniskill_python, tmp_path):
    bags = tmp_path / "bags"

    def run(episodes):
        subprocess.run([maniskill_python, "-m", "rvt_ros.learning.maniskill_demos", "--tasks", "pull_cube", "--episodes", str(episodes),
                        "--seeds", str(SEED), "--cameras", "front", "--size", "32", "--workers", "2", "--out", str(bags)],
                       env=environment_env(node_env(), maniskill_python), check=True, timeout=400)
        return json.loads((bags / "maniskill_demos.json").read_text())["tasks"]["pull_cube"]

    first = run(2)
    assert first["kept"] == 2 and first["attempts"] == 2 + first["planner_failed"] + first["refused"] + first["replay_failed"]
    assert len(list((bags / "pull_cube").iterdir())) == 2  # never more bags than asked, with two at once
    second = run(3)  # the two bags there count: one more scene
    assert second["kept"] == 3 and len(list((bags / "pull_cube").iterdir())) == 3
    assert second["attempts"] == 1 + second["planner_failed"] + second["refused"] + second["replay_failed"]


def test_a_planner_demonstration_bag_has_keyframes_trains_and_replays_through_our_executor(maniskill_python, tmp_path, one_torch_thread):

    from rvt_ros.data.dataset import DatasetConfig, load_samples
    from rvt_ros.episode.deciders import ReplayDecider
    from rvt_ros.episode.loop import EpisodeRunner
    from rvt_ros.episode.sim_env import SimEnv, SimEnvConfig
    from rvt_ros.learning import train
    from rvt_ros.sim.maniskill_process import ManiSkillProcess
    from rvt_ros.sim.tasks.base import Keyframe

    bags = tmp_path / "bags"
    subprocess.run([maniskill_python, "-m", "rvt_ros.learning.maniskill_demos", "--tasks", TASK, "--episodes", "1",
                    "--seeds", str(SEED), "--cameras", "front", "wrist", "--size", "64", "--out", str(bags)],
                   env=environment_env(node_env(), maniskill_python), check=True, timeout=400)
    (bag,) = (bags / TASK).iterdir()
    # reach, grasp, lift to the goal at least: keyframes found by the heuristic, with the gripper closing once
    samples = load_samples(bag, DatasetConfig())
    assert len(samples) >= 3 and {s.source for s in samples} == {"heuristic"}
    assert samples[0].gripper_open and not samples[-1].gripper_open
    assert all(s.command == "pick up the red cube and move it to the green ball" for s in samples)
    out = tmp_path / "run"
    assert train.main(["--data", str(bags), "--out", str(out), "--cache-dir", str(tmp_path / "cache"), "--config", "cpu",
                       "--batch-size", "2", "--threads", "1", "--log-every", "1", "--steps", "2"]) == 0
    rows = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows if r["kind"] == "train"] == [1, 2]
    assert json.loads((out / "checkpoint" / "config.json").read_text())["training"]["data"]["tasks"] == {TASK: len(samples)}

    # the keyframes found, replayed as /rvt/action through our executor (IK, planning, the gripper)
    # into a ManiSkill world in its own process: ManiSkill's verdict is success
    keyframes = [Keyframe(s.position, s.quaternion, s.gripper_open, s.ignore_collisions, name=f"k{i}") for i, s in enumerate(samples)]
    world = ManiSkillProcess(TASK, SEED, cameras=("front", "wrist"), width=64, height=64, python=maniskill_python)
    try:
        env = SimEnv(TASK, 0, SEED, SimEnvConfig(cameras=("front", "wrist"), width=64, height=64), world=world)
        assert not env.success()
        result = EpisodeRunner(env, ReplayDecider(keyframes)).run(env.description())
        assert result.success, result.to_dict()
        assert world.episode()["success"] and not env.rejected
    finally:
        world.close()


@pytest.mark.timeout(600)
def test_eval_in_maniskills_world_reports_its_verdict(maniskill_python, tmp_path, one_torch_thread, monkeypatch):

    from rvt_ros.learning.evaluate import EvalConfig, evaluate

    monkeypatch.setenv("RVT_ROS_MANISKILL_PYTHON", maniskill_python)
    config = EvalConfig(world="maniskill", tasks=[TASK], episodes=1, seed_start=100000, max_steps=1, allow_untrained=True,
                        refuse_ungrounded=False, baselines="none", camera_size=64, out=str(tmp_path / "eval"))
    summary = evaluate(config, progress=False)
    (episode,) = summary["episodes"]
    assert (episode["task"], episode["variation"], episode["seed"]) == (TASK, 0, 100000)
    assert episode["success"] is False and episode["steps"] == 1  # an untrained model: one keyframe, not solved
    assert episode["command"] == "pick up the red cube and move it to the green ball"
    saved = json.loads((tmp_path / "eval" / "eval.json").read_text())
    assert saved["config"]["world"] == "maniskill" and "ManiSkill3" in (tmp_path / "eval" / "eval.md").read_text()


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_eval_through_the_graph_in_maniskills_world_agrees_with_in_process(maniskill_python, ros_env, tmp_path, monkeypatch):

    from test_evaluate import make_checkpoint

    from rvt_ros.ros import eval_client

    monkeypatch.setenv("RVT_ROS_MANISKILL_PYTHON", maniskill_python)
    ckpt = make_checkpoint(tmp_path / "checkpoint", cameras=["front"])
    out = tmp_path / "eval"
    assert eval_client.main(["--world", "maniskill", "--checkpoint", str(ckpt), "--tasks", TASK, "--episodes", "2", "--seeds", "100000",
                             "--max-steps", "1", "--baselines", "none", "--no-refuse-ungrounded", "--ros", "--compare", "--out", str(out),
                             "--threads", "1", "--no-progress"]) == 0
    s = json.loads((out / "eval.json").read_text())
    assert [e["mode"] for e in s["episodes"]] == ["ros", "ros"] and [e["seed"] for e in s["episodes"]] == [100000, 100001]
    assert all(e["first_action"] is not None for e in s["episodes"] + s["inprocess_episodes"])
    ag = s["agreement"]
    assert ag["max_position_m"] < 0.01, ag  # one scene, the same cameras and model, in the graph and in process
