"""`rvt-ros eval --ros`: the evaluation episodes through the node graph.

A Launcher starts sim_node + camera_node + fusion_node + executor_node + policy_node. Per episode
this client sets sim_node's task/variation/seed through its parameter services, calls /sim/reset,
sends the command on /rvt/command and reads the outcome from /rvt/status and /sim/episode.
"""
from __future__ import annotations

import copy
import json
import time

from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter
from std_msgs.msg import String
from std_srvs.srv import Trigger

from rvt_ros.core import schemas, topics
from rvt_ros.learning import evaluate
from rvt_ros.learning.evaluate import EvalConfig, camera_names, first_action
from rvt_ros.learning.evaluate.record import EpisodeRecord
from rvt_ros.ros import tools
from rvt_ros.ros.launcher import Launcher
from rvt_ros.ros.qos import latched, reliable


def main(argv: list[str] | None = None) -> int:
    """`rvt-ros eval`: rvt_ros.learning.evaluate's command, with the node graph for --ros."""
    return evaluate.main(argv, ros_episodes=run_ros_episodes)


def ros_overrides(config: EvalConfig, checkpoint_config: dict, first) -> list[str]:
    task, variation, seed, _ = first
    cams = camera_names(checkpoint_config)
    cam_list = "[" + ",".join(cams) + "]"
    out = [f"sim_node.task:={task}", f"sim_node.variation:={variation}", f"sim_node.seed:={seed}",
           f"camera_node.cameras:={cam_list}", f"camera_node.width:={config.camera_size}", f"camera_node.height:={config.camera_size}",
           f"fusion_node.cameras:={cam_list}", f"policy_node.precision:={config.precision}",
           f"policy_node.test_time_shifts:={config.test_time_shifts or 0}"]
    if config.checkpoint:
        out += [f"fusion_node.checkpoint:={config.checkpoint}", f"policy_node.checkpoint:={config.checkpoint}"]
    else:
        out += ["policy_node.allow_untrained:=true", f"fusion_node.image_size:={checkpoint_config['renderer']['image_size']}"]
    return out


ROS_PROFILE = {
    "description": "rvt-ros eval --ros: sim_node + camera_node + fusion_node + executor_node + policy_node",
    "nodes": [
        {"name": "sim_node", "required": True, "parameters": {}},
        {"name": "camera_node", "parameters": {"rate_hz": 5.0}},
        {"name": "fusion_node", "parameters": {}},
        {"name": "executor_node", "parameters": {}},
        {"name": "policy_node", "parameters": {}},
    ],
}


def run_ros_episodes(config: EvalConfig, checkpoint_config: dict, scenes, cap: int, log=print, stop_after_first: bool = False) -> list[dict]:
    """The scenes through the node graph -> episode records, in the same format as the in-process
    ones (rvt_ros.learning.evaluate)."""
    profile = copy.deepcopy(ROS_PROFILE)
    with Launcher(profile, ros_overrides(config, checkpoint_config, scenes[0]), output="log") as launch, launch.joined():
        return _ros_episodes(config, scenes, cap, launch, log, stop_after_first)


def _ros_episodes(config: EvalConfig, scenes, cap: int, launch, log, stop_after_first: bool) -> list[dict]:

    status_qos, data_qos = latched(10), reliable(50)
    records = []
    with tools.ros_client("eval") as (node, ex):
        got = {"status": [], "action": [], "episode": []}
        node.create_subscription(String, topics.POLICY_STATUS, lambda m: got["status"].append(schemas.parse("policy_status", m.data)), status_qos)
        node.create_subscription(String, topics.ACTION, lambda m: got["action"].append(json.loads(m.data)), data_qos)
        node.create_subscription(String, topics.EPISODE, lambda m: got["episode"].append(json.loads(m.data)), status_qos)
        pub = node.create_publisher(String, topics.COMMAND, data_qos)
        stop = node.create_client(Trigger, topics.POLICY_STOP)
        matched = tools.AllSubscribersMatched(node, pub)

        def last_status() -> dict | None:
            return got["status"][-1] if got["status"] else None

        def ready() -> bool:
            st = last_status()
            return st is not None and st["state"] != "error" and matched() and bool(got["episode"])
        if not tools.spin_until(ex, ready, 300.0):
            raise RuntimeError(f"the policy graph did not come up (logs in {launch.log_dir}): {last_status() or 'no /rvt/status'}")
        # sim_node starts on the first scene, so its startup episode has the first scene's key: only an
        # episode that starts after it comes from our /sim/reset
        last_start = max(float(e.get("start_stamp", e["stamp"])) for e in got["episode"])
        for index, (task, variation, seed, repeat) in enumerate(scenes):
            wall0 = time.perf_counter()
            req = SetParameters.Request(parameters=[Parameter("task", value=task).to_parameter_msg(),
                                                    Parameter("variation", value=int(variation)).to_parameter_msg(),
                                                    Parameter("seed", value=int(seed)).to_parameter_msg()])
            ans = tools._call(node, ex, SetParameters, "/sim_node/set_parameters", req, 30.0)
            if ans is None or not all(r.successful for r in ans.results):
                raise RuntimeError(f"sim_node refused task/variation/seed {task}/{variation}/{seed}")
            ans = tools._call(node, ex, Trigger, topics.SIM_RESET, Trigger.Request(), 60.0)
            if ans is None or not ans.success:
                raise RuntimeError(f"/sim/reset failed: {getattr(ans, 'message', 'no answer')}")

            def fresh_episode():
                for e in reversed(got["episode"]):
                    if (e["task"], e["variation"], e["seed"]) == (task, variation, seed) and e.get("start_stamp", 0) > last_start:
                        return e
                return None
            if not tools.spin_until(ex, lambda: fresh_episode() is not None, 60.0):
                raise RuntimeError(f"no /sim/episode for {task}/{variation}/{seed} after /sim/reset")
            ep = fresh_episode()
            last_start = float(ep.get("start_stamp", ep["stamp"]))
            # the policy has heard of the reset (and is idle on the new scene) before it takes a command
            def on_new_scene() -> bool:
                st = last_status()
                return st is not None and st.get("episode_start_stamp") == last_start and st["state"] == "idle"
            if not tools.spin_until(ex, on_new_scene, 60.0):
                raise RuntimeError(f"policy_node did not report the reset's episode (logs in {launch.log_dir}): "
                                   f"{last_status() or 'no /rvt/status'}")
            command = config.command_for(ep.get("descriptions") or [ep["description"]], index)
            n_status, n_action = len(got["status"]), len(got["action"])
            pub.publish(String(data=command))

            def final():
                for s in got["status"][n_status:]:
                    if s["command"] == command and s["state"] in ("succeeded", "failed", "stopped"):
                        return s
                return None

            def over_cap() -> bool:
                return len(got["action"]) - n_action >= (1 if stop_after_first else cap) \
                    and (last_status() or {}).get("state") == "waiting_for_views"
            deadline = time.monotonic() + config.ros_timeout_s
            stopped_for_cap = False
            while final() is None and time.monotonic() < deadline:
                ex.spin_once(timeout_sec=0.05)
                if not stopped_for_cap and (over_cap() or (stop_after_first and len(got["action"]) > n_action)):
                    stopped_for_cap = True
                    stop.call_async(Trigger.Request())
            st = final()
            success_ep = any(e["success"] and (e["task"], e["variation"], e["seed"]) == (task, variation, seed)
                             and float(e.get("start_stamp", -2)) == last_start for e in got["episode"])
            actions = [a for a in got["action"][n_action:] if a.get("command") == command]
            if st is None:
                outcome, reason = "failed", f"no final /rvt/status within {config.ros_timeout_s} s"
                stop.call_async(Trigger.Request())
            else:
                outcome, reason = st["state"], st["reason"]
            if stopped_for_cap and outcome == "stopped":
                reason = f"max_steps: {cap} keyframes without success" if not stop_after_first else "stopped after the first action"
            success = bool(success_ep or outcome == "succeeded")
            records.append(EpisodeRecord(task, variation, seed, repeat, "ros", command, success, reason, len(actions),
                                         first_action([{"action": a} for a in actions]), time.perf_counter() - wall0).to_dict())
            log(f"ros {task} v{variation} s{seed}: {'ok' if success else 'FAIL'} ({len(actions)} keyframes) {reason}")
    return records


