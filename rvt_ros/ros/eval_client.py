"""`rvt-ros eval --ros`: the evaluation episodes through the node graph.

A Launcher starts sim_node + camera_node + fusion_node + executor_node + policy_node (with --world
maniskill: maniskill_node, named sim_node, in place of the first two). Per episode this client sets
sim_node's task/variation/seed through its parameter services, calls /sim/reset, sends the command
on /rvt/command and reads the outcome from /rvt/status and /sim/episode.
"""
from __future__ import annotations

import copy
import time

from rvt_ros.learning import evaluate
from rvt_ros.learning.evaluate import EvalConfig, camera_names, first_action
from rvt_ros.learning.evaluate.record import EpisodeRecord
from rvt_ros.ros import tools
from rvt_ros.ros.driver import PolicyGraph
from rvt_ros.ros.launcher import Launcher


def main(argv: list[str] | None = None) -> int:
    """`rvt-ros eval`: rvt_ros.learning.evaluate's command, with the node graph for --ros."""
    return evaluate.main(argv, ros_episodes=run_ros_episodes)


def ros_overrides(config: EvalConfig, checkpoint_config: dict, first) -> list[str]:
    task, variation, seed, _ = first
    cams = camera_names(checkpoint_config)
    cam_list = "[" + ",".join(cams) + "]"
    cameras = "sim_node" if config.world == "maniskill" else "camera_node"  # the node that renders them
    out = [f"sim_node.task:={task}", f"sim_node.variation:={variation}", f"sim_node.seed:={seed}",
           f"{cameras}.cameras:={cam_list}", f"{cameras}.width:={config.camera_size}", f"{cameras}.height:={config.camera_size}",
           f"fusion_node.cameras:={cam_list}", f"policy_node.precision:={config.precision}",
           f"policy_node.refuse_ungrounded:={str(config.refuse_ungrounded).lower()}",
           f"policy_node.nearest_trained_command:={str(config.nearest_trained_command).lower()}",
           f"policy_node.test_time_shifts:={config.test_time_shifts or 0}"]
    if config.checkpoint:
        out += [f"fusion_node.checkpoint:={config.checkpoint}", f"policy_node.checkpoint:={config.checkpoint}"]
    else:
        out += ["policy_node.checkpoint:=none", "policy_node.allow_untrained:=true",
                "fusion_node.checkpoint:=none", f"fusion_node.image_size:={checkpoint_config['renderer']['image_size']}"]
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


#: --world maniskill: the ManiSkill world under sim_node's name, so the graph and this client see no difference.
MANISKILL_PROFILE = {
    "description": "rvt-ros eval --ros --world maniskill: maniskill_node (as sim_node) + fusion_node + executor_node + policy_node",
    "nodes": [{"name": "sim_node", "executable": "maniskill_node", "environment": "maniskill", "required": True, "parameters": {}},
              *ROS_PROFILE["nodes"][2:]],
}


def run_ros_episodes(config: EvalConfig, checkpoint_config: dict, scenes, cap: int, log=print, stop_after_first: bool = False) -> list[dict]:
    """The scenes through the node graph -> episode records, in the same format as the in-process
    ones (rvt_ros.learning.evaluate)."""
    profile = copy.deepcopy(MANISKILL_PROFILE if config.world == "maniskill" else ROS_PROFILE)
    with Launcher(profile, ros_overrides(config, checkpoint_config, scenes[0]), output="log") as launch, launch.joined():
        return _ros_episodes(config, scenes, cap, launch, log, stop_after_first)


def _ros_episodes(config: EvalConfig, scenes, cap: int, launch, log, stop_after_first: bool) -> list[dict]:
    records = []
    with tools.ros_client("eval") as (node, ex):
        graph = PolicyGraph(node, ex, history=10)
        try:
            graph.wait_ready(300.0)
        except RuntimeError as e:
            raise RuntimeError(f"{e} (logs in {launch.log_dir})") from None
        for index, (task, variation, seed, repeat) in enumerate(scenes):
            wall0 = time.perf_counter()
            try:
                ep = graph.reset_scene(task, variation, seed)
            except RuntimeError as e:
                raise RuntimeError(f"{e} (logs in {launch.log_dir})") from None
            command = config.command_for(task, ep.get("descriptions") or [ep["description"]], index)
            mark = graph.send(command)
            stopped_for_cap = False

            def over_cap():  # ask for a stop after the first action, or once the cap's are out and the next is awaited
                nonlocal stopped_for_cap
                sent = len(graph.actions_since(mark))
                if not stopped_for_cap and ((stop_after_first and sent > 0)
                                            or (sent >= cap and (graph.last_status or {}).get("state") == "waiting_for_views")):
                    stopped_for_cap = True
                    graph.stop()
            st = graph.follow(mark, config.ros_timeout_s, command, on_poll=over_cap)
            start = float(ep.get("start_stamp", ep["stamp"]))
            success_ep = any(e["success"] and (e["task"], e["variation"], e["seed"]) == (task, variation, seed)
                             and float(e.get("start_stamp", -2)) == start for e in graph.episodes)
            actions = graph.actions_since(mark, command)
            if st is None:
                outcome, reason = "failed", f"no final /rvt/status within {config.ros_timeout_s} s"
                graph.stop()
            else:
                outcome, reason = st["state"], st["reason"]
            if stopped_for_cap and outcome == "stopped":
                reason = f"max_steps: {cap} keyframes without success" if not stop_after_first else "stopped after the first action"
            success = bool(success_ep or outcome == "succeeded")
            records.append(EpisodeRecord(task, variation, seed, repeat, "ros", command, success, reason, len(actions),
                                         first_action([{"action": a} for a in actions]), time.perf_counter() - wall0,
                                         acted_on=st.get("acted_on") if st else None).to_dict())
            log(f"ros {task} v{variation} s{seed}: {'ok' if success else 'FAIL'} ({len(actions)} keyframes) {reason}")
    return records


