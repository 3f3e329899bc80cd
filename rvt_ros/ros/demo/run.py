"""`make demo` / `rvt-ros demo`: the whole ROS stack on one language command, with pictures.

Launches the `sim_demo` profile, or --profile's (sim_node, camera_node, fusion_node, policy_node, executor_node as
separate processes), waits until the policy is ready, sends the task's language command on
/rvt/command, waits for the episode's end on /rvt/status (succeeded | failed | stopped | error),
stops the graph and writes under --out:
- episode.gif: the front camera over the episode (sim time, 5 Hz);
- step_NN.png per keyframe: the 5 virtual views the policy decided from, its translation heatmaps
  (/rvt/heatmaps) over them, and the predicted keyframe (/rvt/action position) projected into each
  view (a cross);
- frame_set.png: one frame set from every camera (RGB and depth), as the cameras deliver it;
- summary.json: success, reason, steps, the decision latency per step (wall s from the arm settling
  to the action, /rvt/status decision_latency_s), the actions, node restarts and the files.
Exit code 0 when the task succeeded; otherwise 1 with the reason printed (the episode failed, a
node died, the graph did not come up), 2 for a usage error.

Defaults: the sim_demo profile's scene (turn_tap, variation 1, "turn the left tap clockwise", seed
100001, a validation seed); --task/--variation/--seed pick another scene, --command sends another
text than the scene's description. The checkpoint is --checkpoint DIR, else the shipped one (rvt_ros.policy.shipped:
$RVT_ROS_CHECKPOINT, the installed package, the source tree). Without one the demo
refuses to run unless --allow-untrained: then it runs a random cpu-preset model and says so; that
model will not succeed, so the exit code is 1 with reason "...". --untrained runs the random model
even when a checkpoint ships.
A node that dies during the episode ends it: the demo reports the death as the episode's end (the
respawned policy does not resume a half-done command: it cannot know what the arm did meanwhile),
with whether the arm held still and whether any action came after the death.
"""
from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from rvt_ros.core import topics
from rvt_ros.core.arguments import add_arguments, from_arguments
from rvt_ros.episode.loop import FINAL_STATES
from rvt_ros.perception.render import OrthoRenderer
from rvt_ros.policy.mvt import MVTConfig
from rvt_ros.policy.shipped import NO_CHECKPOINT, resolve_checkpoint
from rvt_ros.ros.demo.client import DemoClient
from rvt_ros.ros.demo.figures import contact_sheet, step_figure, write_gif
from rvt_ros.ros.driver import GraphNotReady
from rvt_ros.ros.launcher import Launcher, NodeSpec, Profile


@dataclass
class DemoConfig:
    """`rvt-ros demo`'s flags (core.arguments derives them). The scene not given is the sim_demo
    profile's (a validation scene the shipped checkpoint solves, in process and through ROS)."""

    out: str = field(default="demo_output", metadata={"help": "output folder"})
    profile: str = field(default="sim_demo", metadata={"help": "launch profile (maniskill_demo: a ManiSkill3 task; make install-maniskill)"})
    task: str | None = field(default=None, metadata={"help": "task (default: the sim_demo profile's)"})
    variation: int | None = field(default=None, metadata={"help": "variation (default: the profile's)"})
    seed: int | None = field(default=None, metadata={"help": "scene seed (default: the profile's)"})
    command: str = field(default="", metadata={"help": "language command (default: the scene's description)"})
    checkpoint: str = field(default="", metadata={"help": "checkpoint directory (default: the shipped one)"})
    allow_untrained: bool = field(default=False, metadata={"help": "run a random model when there is no checkpoint"})
    untrained: bool = field(default=False, metadata={"help": "run a random model even when a checkpoint ships (checks the failure path)"})
    timeout: float = field(default=900.0, metadata={"help": "wall s for the episode"})
    startup_timeout: float = field(default=240.0, metadata={"help": "wall s for the graph to come up"})
    record: str = field(default="", metadata={"help": "also record the run into bags under this folder (recorder_node)"})
    set: list = field(default_factory=list, metadata={"append": True, "metavar": "NODE.PARAM:=VALUE",
                                                      "help": "extra parameter override (repeatable)"})
    respawn_timeout: float = field(default=180.0, metadata={"hidden": True})  # wall s to see a dead node come back
    hold_check_s: float = field(default=5.0, metadata={"hidden": True})  # then how long the arm must hold still


def build_profile(args: DemoConfig, checkpoint: Path | None) -> tuple[Profile, list[str]]:
    profile = Profile.load(args.profile)
    overrides = [f"sim_node.{name}:={value}" for name, value in (("task", args.task), ("variation", args.variation), ("seed", args.seed))
                 if value is not None]
    if checkpoint is not None:
        overrides += [f"policy_node.checkpoint:={checkpoint}", f"fusion_node.checkpoint:={checkpoint}"]
    else:
        overrides += ["policy_node.checkpoint:=none", "policy_node.allow_untrained:=true",
                      "fusion_node.checkpoint:=none", f"fusion_node.image_size:={MVTConfig.preset('cpu').image_size}"]
    if args.record:
        profile.nodes.append(NodeSpec("recorder_node", parameters={"out_dir": str(Path(args.record).resolve())}))
    return profile, overrides + list(args.set)


class Outcome:
    def __init__(self):
        self.state = "not started"
        self.reason = ""
        self.died: dict[str, list[int]] = {}
        self.arm_speed_after_s: float | None = None
        self.actions_after_death = 0


def run_episode(launch: Launcher, client: DemoClient, args: DemoConfig, say, during_episode=None) -> tuple[Outcome, str]:
    """Wait for the graph, send the command, follow the episode to its end (client.graph, the one ROS
    episode driver). Returns (outcome, command). during_episode(launch, started, actions): called at
    every poll while the episode runs (the tests inject faults with it); started: the policy took the
    command; actions: how many it sent."""
    out = Outcome()
    graph = client.graph
    base_restarts = {n: launch.restarts(n) for n in launch.nodes}

    def dead() -> str | None:
        for n in launch.nodes:
            if launch.restarts(n) > base_restarts[n] or (launch.exit_codes(n) and not launch.alive(n)):
                codes = launch.exit_codes(n)
                out.died[n] = codes
                return f"node {n} died (exit code {codes[-1] if codes else '?'})"
        return None

    def no_death_while_starting() -> None:
        problem = dead()
        if problem:
            raise GraphNotReady(f"{problem} while the graph came up")

    # 1. the graph comes up: the scene, the executor, the views config, a policy ready for commands,
    # and views already arriving, so that the first decision's views are in the pictures
    try:
        graph.wait_ready(args.startup_timeout, also={topics.EXECUTOR_STATUS: lambda: client.executor_status is not None,
                                                     topics.VIRTUAL_VIEWS_CONFIG: lambda: client.views_config is not None,
                                                     topics.VIRTUAL_VIEWS: lambda: bool(client.views)},
                         on_poll=no_death_while_starting)
    except GraphNotReady as e:
        out.state, out.reason = "error", f"{e}; see {launch.log_dir}"
        return out, ""

    episode = graph.episode
    command = args.command or episode["description"]
    say(f"command {command!r} (task {episode['task']} v{episode['variation']} seed {episode['seed']})")
    mark = graph.send(command)

    # 2. the episode
    said = {"seen": mark[0], "last": None}
    problem = None

    def say_progress() -> None:
        statuses = graph.statuses
        for s in statuses[said["seen"]:]:
            if (s["state"], s["step"]) != said["last"] and s["state"] in ("executing", *FINAL_STATES):
                said["last"] = (s["state"], s["step"])
                lat = s.get("decision_latency_s")
                say(f"step {s['step']}: {s['state']}" + (f" ({s['reason']})" if s["reason"] else "")
                    + (f", decided in {lat:.2f} s" if lat is not None and s["state"] == "executing" else ""))
        said["seen"] = len(statuses)

    def poll() -> bool:
        nonlocal problem
        say_progress()
        if during_episode is not None:
            during_episode(launch, graph.started(mark, command), len(graph.actions))
        problem = dead()
        return problem is not None

    final = graph.follow(mark, args.timeout, command, on_poll=poll)
    say_progress()
    if final is not None:
        out.state, out.reason = final["state"], final["reason"]
    elif problem:
        died_at = time.monotonic()
        actions_at_death = len(graph.actions)
        respawned = ready = False
        name = next(iter(out.died))
        n_seen = len(graph.statuses)
        while time.monotonic() < died_at + args.respawn_timeout:  # see the node come back
            respawned = respawned or (launch.alive(name) and launch.restarts(name) > base_restarts[name])
            ready = any(s["state"] == "idle" for s in graph.statuses[n_seen:])
            if respawned and (name != "policy_node" or ready):
                break
            time.sleep(0.2)
        time.sleep(args.hold_check_s)  # the executor finishes what it had, then must hold still
        out.actions_after_death = len(graph.actions) - actions_at_death
        out.arm_speed_after_s = client.arm_speed(1.0)
        out.state = "failed"
        out.reason = (f"{problem} at step {len(graph.actions)} of the episode; "
                      + ("the launcher respawned it" if respawned else "it was not respawned")
                      + (" and it is ready for a new command" if name == "policy_node" and ready else "")
                      + f"; no new action after its death: {out.actions_after_death == 0}"
                      + (f"; arm speed {out.arm_speed_after_s:.4f} rad/s {args.hold_check_s:.0f} s later" if out.arm_speed_after_s is not None else "")
                      + "; the episode was abandoned (the respawned policy does not resume a command)")
    else:
        out.state, out.reason = "failed", f"no end of the episode within {args.timeout:.0f} s (wall)"
    client.request_frame()  # the end state, in the GIF
    time.sleep(2.0)  # the last frames and heatmaps in flight
    return out, command


def write_outputs(client: DemoClient, out_dir: Path, outcome: Outcome, command: str, meta: dict) -> dict:

    out_dir.mkdir(parents=True, exist_ok=True)
    files = {}
    episode = dict(client.graph.episode or {})
    statuses = list(client.graph.statuses)
    actions = [a for a in client.graph.actions if a.get("command") == command]
    with client.lock:
        views, heatmaps = dict(client.views), dict(client.heatmaps)
        frame_set, front, config = client.frame_set, list(client.front), client.views_config
    if frame_set is not None:
        stamp_ns, frames = frame_set
        path = out_dir / "frame_set.png"
        contact_sheet(frames, client.cameras, path,
                      f"{episode.get('task')} v{episode.get('variation')} seed {episode.get('seed')}: \"{episode.get('description')}\" at t={stamp_ns * 1e-9:.3f} s")
        files["frame_set"] = str(path)
    if front:
        path = out_dir / "episode.gif"
        ours = [s["stamp"] for s in statuses if s.get("command") == command]
        t0 = min(ours) - 2.0 if ours else -np.inf  # from just before the command
        write_gif([f for f in front if f[0] >= t0], path)
        files["episode_gif"] = str(path)
    renderer = OrthoRenderer.from_config(config) if config else None
    latency = {}
    for s in statuses:
        if s.get("action_id") and s.get("decision_latency_s") is not None:
            latency.setdefault(s["action_id"], s["decision_latency_s"])
    steps = []
    for k, a in enumerate(actions):
        key = int(round((a.get("observation_stamp") or 0.0) * 1e9))
        v = views.get(key)
        h = heatmaps.get(key)
        if v is None and views:  # missed that frame set: the nearest one, said so in the summary
            near = min(views, key=lambda t: abs(t - key))
            if abs(near - key) < 0.5e9:
                v = views[near]
                entry_note = f"views of {near * 1e-9:.3f} s (the decision's frame set was not received)"
            else:
                entry_note = ""
        else:
            entry_note = ""
        entry = {"step": a["step"], "id": a["id"], "observation_stamp": a.get("observation_stamp"), "position": a["position"],
                 "quaternion": a["quaternion"], "gripper_open": a["gripper_open"], "ignore_collisions": a.get("ignore_collisions"),
                 "decision_latency_s": latency.get(a["id"]), "heatmaps": h is not None, "views": v is not None}
        if entry_note:
            entry["note"] = entry_note
        if v is not None:
            uv = None
            if renderer is not None:
                uv_t, _ = renderer.project(torch.tensor([a["position"]], dtype=torch.float32))
                uv = uv_t[:, 0].numpy()
                entry["keyframe_px"] = uv.round(2).tolist()
            if h is not None:
                S = v.shape[1]
                peaks = [np.unravel_index(int(np.argmax(h[i * S:(i + 1) * S])), (S, S))[::-1] for i in range(v.shape[0] // S)]
                entry["heatmap_peak_px"] = [[int(c), int(r)] for c, r in peaks]
            path = out_dir / f"step_{k:02d}.png"
            g = "open" if a["gripper_open"] else "close"
            step_figure(v, h, uv, path, f"step {a['step']}: \"{command}\" -> ({', '.join(f'{x:.3f}' for x in a['position'])}) m, gripper {g}"
                        + (f", decided in {entry['decision_latency_s']:.2f} s" if entry["decision_latency_s"] is not None else ""))
            entry["png"] = str(path)
        steps.append(entry)
    files["steps"] = [s["png"] for s in steps if "png" in s]
    final_step = next((s["step"] for s in reversed(statuses) if s.get("command") == command), 0)
    summary = {
        "success": outcome.state == "succeeded",
        "state": outcome.state,
        "reason": outcome.reason,
        "command": command,
        "task": episode.get("task"), "variation": episode.get("variation"), "seed": episode.get("seed"),
        "steps": final_step,
        "actions": len(actions),
        "decision_latency_s": [s["decision_latency_s"] for s in steps],
        "step_details": steps,
        "node_deaths": outcome.died,
        "actions_after_node_death": outcome.actions_after_death if outcome.died else None,
        "arm_speed_after_node_death_rad_s": outcome.arm_speed_after_s,
        "files": files,
        **meta,
    }
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary


def main(argv=None, during_episode=None) -> int:
    """`rvt-ros demo ARGS`; during_episode: see run_episode. Returns the exit code."""
    parser = argparse.ArgumentParser(prog="rvt-ros demo", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(parser, DemoConfig)
    args = from_arguments(DemoConfig, parser.parse_args(argv))

    def say(text: str) -> None:
        print(f"demo: {text}", flush=True)

    try:
        checkpoint, found = resolve_checkpoint(NO_CHECKPOINT if args.untrained else args.checkpoint)
    except ValueError as e:  # a $RVT_ROS_CHECKPOINT without a config.json
        say(f"FAILED: {e}")
        return 2
    if checkpoint is not None and not (checkpoint / "config.json").is_file():
        say(f"FAILED: --checkpoint {args.checkpoint}: no config.json there")
        return 2
    if checkpoint is None and not (args.allow_untrained or args.untrained):
        say(f"FAILED: {found}: pass --checkpoint DIR (a trained model, `rvt-ros train`), "
            "or --allow-untrained to run the graph with a random model")
        return 2
    if checkpoint is None:
        say("*** NO TRAINED CHECKPOINT: running an UNTRAINED (random) model. The graph, the pictures and the "
            "summary are real, but the episode will NOT succeed. ***")
    else:
        checkpoint = checkpoint.resolve()
        say(f"checkpoint {checkpoint} ({found})")
    profile, overrides = build_profile(args, checkpoint)
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    # an earlier run's pictures would pass for this run's (a step this one has no views for)
    for old in [*out_dir.glob("step_*.png"), out_dir / "episode.gif", out_dir / "frame_set.png", out_dir / "summary.json"]:
        old.unlink(missing_ok=True)
    t_start = time.monotonic()
    client = None
    with Launcher(profile, overrides, output="log") as launch:
        say(f"graph on ROS_DOMAIN_ID={launch.domain_id}, logs in {launch.log_dir}")
        try:
            client = DemoClient(launch.domain_id)
            outcome, command = run_episode(launch, client, args, say, during_episode)
            restarts = {n: launch.restarts(n) for n in launch.nodes}
        except BaseException:
            if client is not None:
                client.close()
            raise
        say("stopping the graph")
    client.close()
    meta = {"checkpoint": str(checkpoint) if checkpoint else "untrained", "untrained": checkpoint is None,
            "profile": args.profile, "overrides": overrides, "restarts": restarts, "log_dir": str(launch.log_dir),
            "wall_s": round(time.monotonic() - t_start, 1)}
    if checkpoint is None and outcome.state != "succeeded":
        outcome.reason += " (an untrained model: not expected to succeed)"
    summary = write_outputs(client, out_dir, outcome, command, meta)
    say(f"wrote {out_dir}/summary.json, {len(summary['files'].get('steps', []))} step picture(s)"
        + (", episode.gif" if "episode_gif" in summary["files"] else "") + (", frame_set.png" if "frame_set" in summary["files"] else ""))
    if summary["success"]:
        say(f"SUCCEEDED in {summary['steps']} step(s): {outcome.reason}")
        return 0
    say(f"FAILED ({outcome.state}): {outcome.reason}")
    return 1


if __name__ == "__main__":
    raise SystemExit(main())
