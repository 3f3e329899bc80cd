"""Replay one evaluation episode and show, keyframe by keyframe, what the policy asked and what the arm did.

    python -m rvt_ros.benchmarks.probes.replay_episode --checkpoint checkpoints/rvt_suite_cpu --task turn_tap --seed 100203 \
        --eval-json checkpoints/rvt_suite_cpu/eval/eval.json --out /tmp/replay_turn_tap_100203.json

The scene is the one `rvt-ros eval` runs for that seed (its variation by EvalConfig.variation_for,
unless --variation is given) and the episode runs as one of its workers does (one torch thread, the
shared EpisodeRunner), so a replay of a seed reproduces that seed's eval.json keyframes when both
ran on the same kind of CPU (on another, other kernels can move a heatmap's peak by a pixel, about
6 mm at 110 px); with --eval-json the script checks that and says where they first differ.

Per keyframe: the action (position m, yaw deg, gripper, collisions), the executor's final state and
reason, the planned joint change (max |q_goal - q_start| over the joints, rad, from the first arm
goal's start to the last one's end), the joint change made (rad), how far the hand ended from the
target ("off", mm: the executor's remaining error; an arm held by a contact settles short and the
action still succeeds, with reached false), controller rejections, and the props' joints after it
(m or rad); the JSON also has every body's position after it (m). Why: an eval row says only how
an episode ended; this says which keyframe went wrong and whether the policy, the planner or the
arm is to blame.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from rvt_ros.episode.sim_env import SimEnvHooks, make_env
from rvt_ros.learning import evaluate as ev
from rvt_ros.report import write_result
from rvt_ros.sim.tasks.grasps import yaw_of

POSITION_TOLERANCE_M = 0.002  # eval.json rounds positions to mm


class KeyframeLog:
    """SimEnv hooks that collect, per action, the arm goals sent and the final executor status."""

    def __init__(self, env):
        self.rows: list[dict] = []
        self.env = env

    def hooks(self) -> SimEnvHooks:
        return SimEnvHooks(action=self.on_action, arm_goal=self.on_arm_goal, status=self.on_status)

    def on_action(self, action: dict) -> None:
        self.rows.append({"action": action, "q_before": self.env.executor.q().copy(), "goals": [],
                          "rejected_before": len(self.env.rejected), "status": None})

    def on_arm_goal(self, goal, now_s: float) -> None:
        if self.rows:
            self.rows[-1]["goals"].append(np.asarray(goal.positions, float))

    def on_status(self, message: dict) -> None:
        if self.rows and message.get("state") in ("succeeded", "failed", "stopped"):
            row = self.rows[-1]
            row["status"] = message
            row["q_after"] = self.env.executor.q().copy()
            row["rejected"] = self.env.rejected[row["rejected_before"]:]
            state = self.env.scene.object_state()
            row["props"] = {k: round(float(v), 4) for k, v in state.joints.items()}
            row["bodies_m"] = {k: [round(float(c), 3) for c in pose[0]] for k, pose in state.poses.items()}


def summarize(row: dict) -> dict:
    a, s = row["action"], row["status"] or {}
    goals = row["goals"]  # a plan may send several (a retreat, then the move)
    start, end = (goals[0][0], goals[-1][-1]) if goals else (None, None)
    return {
        "step": int(a["step"]), "position_m": [round(float(v), 3) for v in a["position"]],
        "yaw_deg": round(float(np.degrees(yaw_of(a["quaternion"]))), 1), "gripper_open": bool(a["gripper_open"]),
        "ignore_collisions": bool(a["ignore_collisions"]), "state": s.get("state"), "reason": s.get("reason", ""),
        "planned_rad": None if end is None else round(float(np.max(np.abs(end - start))), 4),
        "moved_rad": round(float(np.max(np.abs(row["q_after"] - row["q_before"]))), 4) if "q_after" in row else None,
        "q_start": None if start is None else np.round(start, 3).tolist(),
        "q_goal": None if end is None else np.round(end, 3).tolist(),
        "arm_goals": len(goals), "reached": s.get("reached"), "remaining_error": s.get("remaining_error"),
        "rejected": row.get("rejected", []), "props": row.get("props", {}), "bodies_m": row.get("bodies_m", {}),
    }


def first_difference(replayed: list[dict], recorded: list[dict]) -> str | None:
    """None if the keyframes agree (positions within POSITION_TOLERANCE_M, same gripper), else where not."""
    for k, (a, b) in enumerate(zip(replayed, recorded)):
        gap = float(np.max(np.abs(np.subtract(a["position_m"], b["position"]))))
        if gap > POSITION_TOLERANCE_M or a["gripper_open"] != b["gripper_open"]:
            return f"keyframe {k}: replayed {a['position_m']} open={a['gripper_open']}, eval.json {b['position']} open={b['gripper_open']}"
    if len(replayed) != len(recorded):
        return f"{len(replayed)} keyframes replayed, {len(recorded)} in eval.json"
    return None


def recorded_episode(path: Path, task: str, seed: int) -> dict:
    for rec in json.loads(path.read_text())["episodes"]:
        if rec["task"] == task and rec["seed"] == seed and rec.get("mode", "inprocess") == "inprocess":
            return rec
    raise SystemExit(f"{path}: no in-process episode of {task} seed {seed}")


def table(rows: list[dict]) -> str:
    lines = ["step  position (m)            yaw   open  state      planned  moved  off(mm)  props / reason"]
    for r in rows:
        props = " ".join(f"{k.split('/')[-1]}={v:+.3f}" for k, v in r["props"].items())
        planned = "-" if r["planned_rad"] is None else f"{r['planned_rad']:.3f}"
        moved = "-" if r["moved_rad"] is None else f"{r['moved_rad']:.3f}"
        off = "-" if not r["remaining_error"] else f"{1000 * r['remaining_error']['position_m']:.0f}"
        lines.append(f"{r['step']:>4}  {str(r['position_m']):<22} {r['yaw_deg']:>6.1f}  {str(r['gripper_open'])[0]}     "
                     f"{str(r['state']):<10} {planned:>7}  {moved:>6}  {off:>7}  {props}")
        if r["state"] != "succeeded":
            lines.append(f"      {r['reason']}" + (f"; rejected: {r['rejected']}" if r["rejected"] else ""))
    return "\n".join(lines)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--test-time-shifts", type=int, default=None, help="copies of the scene per decision (default: the checkpoint's)")
    ap.add_argument("--task", required=True)
    ap.add_argument("--seed", type=int, required=True)
    ap.add_argument("--variation", type=int, default=None, help="default: the one rvt-ros eval gives this seed")
    ap.add_argument("--command", default=None, help="free-text command instead of the task's template")
    ap.add_argument("--eval-json", type=Path, default=None, help="check the replay against this eval.json's episode")
    ap.add_argument("--out", type=Path, default=None, help="write the per-keyframe rows here (JSON)")
    args = ap.parse_args(argv)

    torch.set_num_threads(1)  # as an eval worker: the same arithmetic, the same keyframes
    config = ev.EvalConfig(checkpoint=args.checkpoint, tasks=[args.task], command=args.command, baselines="none",
                           test_time_shifts=args.test_time_shifts)
    variation = config.variation_for(args.task, args.seed) if args.variation is None else args.variation
    agent, ckpt_config, _ = ev.load_agent(config)
    env = make_env(args.task, variation, args.seed, ev.env_config(config, ckpt_config))
    log = KeyframeLog(env)
    env.hooks = log.hooks()
    record = ev.run_policy_episode(env, agent, config, args.task, variation, args.seed, 0, 0)
    env.close()

    rows = [summarize(r) for r in log.rows]
    print(f"{args.task} variation {variation} seed {args.seed}: \"{record['command']}\"")
    print(table(rows))
    print(f"-> {record['outcome']}: {record['reason']} ({record['steps']} keyframes, {record['sim_s']:.1f} s sim)")
    out = {"task": args.task, "variation": variation, "seed": args.seed, "checkpoint": args.checkpoint,
           "command": record["command"], "outcome": record["outcome"], "reason": record["reason"], "keyframes": rows}
    if args.eval_json is not None:
        recorded = recorded_episode(args.eval_json, args.task, args.seed)
        out["differs_from_eval"] = first_difference(rows, recorded["keyframes"])
        print("matches eval.json" if out["differs_from_eval"] is None else f"differs from eval.json: {out['differs_from_eval']}")
    write_result(args.out, out)
    return out


if __name__ == "__main__":
    main()
