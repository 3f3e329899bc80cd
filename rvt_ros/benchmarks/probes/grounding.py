"""Language grounding in closed loop: did each episode move the part its command names?

    python -m rvt_ros.benchmarks.probes.grounding checkpoints/rvt_suite_cpu/eval/eval.json [--grasps] [--out grounding.json]

Reads the props' final joints that `rvt-ros eval` keeps per episode (`object_joints`), for the
tasks whose variations name one of several identical parts:
- open_drawer, put_item_in_drawer: the drawer open most at the end, if open by at least the
  task's CLOSED_M (3 cm), against the drawer the variation names;
- turn_tap: the tap turned most at the end, if by at least the task's IDLE_DEG (20 deg), and the
  way it turned, against the variation's tap and direction.
With --grasps it also rebuilds each drawer scene (the simulator, no rendering) and reports where
the episode first closed the gripper: on the handle of which drawer (within GRASP_NEAR_M of it),
or nowhere near one; and each slide_block_to_target scene: which target the first keyframe stopped
over (within ABOVE_NEAR_M of its centre, or neither), and which target the run-up keyframe (the
one before the first descent to push height) set up a push towards: the colour of the target
whose run-up point (where the expert goes, behind the block) lies nearest it, within
RUN_UP_NEAR_M, or neither; and how far the run-up keyframe's direction from the block turns away
from the expert's push line (median, and within RUN_UP_TURN_DEG). An eval.json of slide episodes
alone works with --grasps.
Prints, per task, what was asked against what happened (confusion tables, successes in brackets),
and writes the same numbers as JSON.
"""
from __future__ import annotations

import argparse
import json
from collections import defaultdict

import numpy as np

from rvt_ros.episode.sim_env import SimEnv, SimEnvConfig
from rvt_ros.report import write_result
from rvt_ros.sim.tasks import cabinet, open_drawer, slide_block_to_target, turn_tap

GRASP_NEAR_M = 0.03  # a first grasp this close to a handle counts as on it (handles are 13 cm apart)
RUN_UP_NEAR_M = 0.05  # a run-up keyframe this close (in x, y) to a target's run-up point aims at that target
ABOVE_NEAR_M = slide_block_to_target.TARGET_M / 2  # a first keyframe this close (x, y) to a target's centre is over it
RUN_UP_TURN_DEG = 15.0  # a run-up keyframe this close in angle (about the block) to the expert's line is counted as on it
PUSH_LOW_M = 0.06  # a slide keyframe below this height is down at the block (pushes at 2 cm, approaches at 12)


def drawer_moved(variation: int, joints: dict) -> tuple[str, str]:
    """-> (the drawer asked for, the drawer open most if open CLOSED_M or more, else "none")."""
    openings = [joints.get(f"cabinet/drawer_{d}", 0.0) for d in cabinet.DRAWERS]
    k = int(np.argmax(openings))
    return cabinet.DRAWERS[variation], (cabinet.DRAWERS[k] if openings[k] >= open_drawer.CLOSED_M else "none")


def tap_moved(variation: int, joints: dict) -> tuple[str, str]:
    """-> (the tap and way asked for, the tap turned most and its way if by IDLE_DEG or more, else "none")."""
    asked = f"{turn_tap.SIDES[variation // 2]} {turn_tap.DIRECTIONS[variation % 2]}"
    angles_deg = {s: np.degrees(joints.get(f"tap/{s}", 0.0)) for s in turn_tap.SIDES}
    side = max(angles_deg, key=lambda s: abs(angles_deg[s]))
    if abs(angles_deg[side]) < turn_tap.IDLE_DEG:
        return asked, "none"
    return asked, f"{side} {'anticlockwise' if angles_deg[side] > 0 else 'clockwise'}"


CLASSIFIERS = {"open_drawer": drawer_moved, "put_item_in_drawer": drawer_moved, "turn_tap": tap_moved}
PARTS = {"open_drawer": cabinet.DRAWERS, "put_item_in_drawer": cabinet.DRAWERS,
         "turn_tap": tuple(f"{s} {d}" for s in turn_tap.SIDES for d in turn_tap.DIRECTIONS)}


class Scenes:
    """An episode's scene at its start, rebuilt in a simulator without cameras -> (TaskScene, ObjectState)."""

    def __init__(self):
        self.env = None

    def __call__(self, task: str, variation: int, seed: int):
        if self.env is None:
            self.env = SimEnv(task, variation, seed, SimEnvConfig(cameras=("front",), width=8, height=8))
        else:
            self.env.reset(task, variation, seed)
        return self.env.scene.task, self.env.scene.object_state()


def drawer_handles(state) -> np.ndarray:  # (3, 3) m, panda_link0
    return np.array([cabinet.handle_position(state, k) for k in range(len(cabinet.DRAWERS))])


def drawer_grasped(episode: dict, handles: np.ndarray) -> tuple[str, str]:
    """-> (the drawer asked for, the drawer whose handle the first closing keyframe is on,
    "no handle" if none is within GRASP_NEAR_M, or "no grasp")."""
    asked = cabinet.DRAWERS[int(episode["variation"])]
    closing = [k for k in episode["keyframes"] if not k["gripper_open"]]
    if not closing:
        return asked, "no grasp"
    distance_m = np.linalg.norm(handles - np.asarray(closing[0]["position"]), axis=1)
    k = int(np.argmin(distance_m))
    return asked, (cabinet.DRAWERS[k] if distance_m[k] <= GRASP_NEAR_M else "no handle")


def run_up_xy(state, target: str) -> np.ndarray:
    """(2,) m: where the expert's first keyframe would go to push the block onto `target`."""
    block = np.asarray(state.poses["block"][0][:2])
    goal = np.asarray(state.poses[target][0][:2])
    d = (goal - block) / np.linalg.norm(goal - block)
    t = slide_block_to_target
    return block - (t.BLOCK_M / 2 + t.FINGER_HALF_M + t.RUN_UP_M) * d


def run_up_keyframe(episode: dict) -> dict:
    """The keyframe before the first one below PUSH_LOW_M (the first keyframe if none goes down)."""
    keyframes = episode["keyframes"]
    low = next((i for i, k in enumerate(keyframes) if k["position"][2] < PUSH_LOW_M), 0)
    return keyframes[max(low - 1, 0)]


def push_aimed(episode: dict, state, scene_colors: dict) -> tuple[str, str]:
    """-> (the target colour asked for, the colour of the target whose run-up point the run-up
    keyframe is nearest, within RUN_UP_NEAR_M, or "neither")."""
    asked = slide_block_to_target.TARGET_COLORS[int(episode["variation"])]
    points = {name: run_up_xy(state, name) for name in scene_colors}
    return asked, nearest_color(run_up_keyframe(episode)["position"][:2], points, scene_colors, RUN_UP_NEAR_M)


def run_up_angle_deg(episode: dict, state) -> float:
    """Degrees, anticlockwise, in (-180, 180]: the run-up keyframe's direction from the block's centre
    against that of the asked target's run-up point (0: the push is set up along the expert's line)."""
    block = np.asarray(state.poses["block"][0][:2])
    got = np.asarray(run_up_keyframe(episode)["position"][:2]) - block
    want = run_up_xy(state, "target") - block
    turn = np.arctan2(want[0] * got[1] - want[1] * got[0], want @ got)
    return float(np.degrees(turn))


def first_stop_over(episode: dict, state, scene_colors: dict) -> tuple[str, str]:
    """-> (the target colour asked for, the colour of the target the first keyframe is over,
    within ABOVE_NEAR_M of its centre in x, y, or "neither")."""
    asked = slide_block_to_target.TARGET_COLORS[int(episode["variation"])]
    centres = {name: state.poses[name][0][:2] for name in scene_colors}
    return asked, nearest_color(episode["keyframes"][0]["position"][:2], centres, scene_colors, ABOVE_NEAR_M)


def nearest_color(xy, points: dict, scene_colors: dict, within_m: float) -> str:
    """The colour of the target whose point (name -> (2,) m) is nearest xy, if within within_m, else "neither"."""
    distance_m = {name: float(np.linalg.norm(np.asarray(xy) - np.asarray(p))) for name, p in points.items()}
    nearest = min(distance_m, key=distance_m.get)
    return scene_colors[nearest] if distance_m[nearest] <= within_m else "neither"


def confusion(title: str, rows, columns, counts: dict) -> dict:
    """Print counts[row][column] = [episodes, successes] as a markdown table -> the same as a dict."""
    print(f"\n{title}: episodes (successes), asked (rows) against what happened (columns)")
    print("| asked | " + " | ".join(columns) + " |")
    print("|---" * (len(columns) + 1) + "|")
    for r in rows:
        print(f"| {r} | " + " | ".join(f"{counts[r][c][0]} ({counts[r][c][1]})" for c in columns) + " |")
    hits = sum(counts[r][r][0] for r in rows)
    total = sum(n for r in rows for n, _ in counts[r].values())
    print(f"as asked in {hits} of {total} episodes")
    return {"table": {r: {c: {"episodes": n, "successes": k} for c, (n, k) in counts[r].items()} for r in rows},
            "as_asked": hits, "episodes": total}


def tally() -> dict:
    return defaultdict(lambda: defaultdict(lambda: [0, 0]))  # row -> column -> [episodes, successes]


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("eval_json", help="an eval.json written by rvt-ros eval")
    ap.add_argument("--grasps", action="store_true", help="also where each drawer episode first grasped and where each slide episode first aimed (rebuilds the scenes)")
    ap.add_argument("--out", default=None, help="JSON file")
    args = ap.parse_args(argv)

    episodes = json.load(open(args.eval_json))["episodes"]
    moved: dict = defaultdict(tally)  # task -> asked -> moved -> [episodes, successes]
    grasped: dict = defaultdict(tally)
    aimed = tally()  # slide_block_to_target: asked colour -> aimed colour -> [episodes, successes]
    over = tally()  # slide_block_to_target: asked colour -> colour under the first keyframe -> [episodes, successes]
    angles_deg = []  # slide_block_to_target: run_up_angle_deg per episode
    scenes = Scenes()
    for e in episodes:
        if args.grasps and e["task"] == "slide_block_to_target" and e["keyframes"]:
            scene, state = scenes(e["task"], int(e["variation"]), int(e["seed"]))
            colors = {b.name: b.attrs["color"] for b in scene.bodies if b.kind == "target"}
            for table, judge in ((aimed, push_aimed), (over, first_stop_over)):
                asked, where = judge(e, state, colors)
                table[asked][where][0] += 1
                table[asked][where][1] += bool(e["success"])
            angles_deg.append(run_up_angle_deg(e, state))
        classify = CLASSIFIERS.get(e["task"])
        if classify is None or e.get("object_joints") is None:
            continue
        asked, what = classify(int(e["variation"]), e["object_joints"])
        moved[e["task"]][asked][what][0] += 1
        moved[e["task"]][asked][what][1] += bool(e["success"])
        if args.grasps and e["task"] in ("open_drawer", "put_item_in_drawer"):
            asked, where = drawer_grasped(e, drawer_handles(scenes(e["task"], int(e["variation"]), int(e["seed"]))[1]))
            grasped[e["task"]][asked][where][0] += 1
            grasped[e["task"]][asked][where][1] += bool(e["success"])
    if not moved and not aimed:
        raise SystemExit(f"{args.eval_json}: no episode of {sorted(CLASSIFIERS)} with object_joints"
                         + ("" if args.grasps else " (slide_block_to_target needs --grasps)"))
    result = {"eval_json": args.eval_json, "moved": {}, "first_grasp": {}, "first_push": None, "first_stop": None,
              "run_up_angle": None}
    for task in sorted(moved):
        result["moved"][task] = confusion(f"{task}, what moved", PARTS[task], list(PARTS[task]) + ["none"], moved[task])
    for task in sorted(grasped):
        result["first_grasp"][task] = confusion(f"{task}, the handle of the first grasp", PARTS[task],
                                                list(PARTS[task]) + ["no handle", "no grasp"], grasped[task])
    if aimed:
        colors = slide_block_to_target.TARGET_COLORS
        result["first_push"] = confusion("slide_block_to_target, the target the run-up keyframe set up a push towards",
                                         colors, list(colors) + ["neither"], aimed)
        result["first_stop"] = confusion("slide_block_to_target, the target the first keyframe stopped over",
                                         colors, list(colors) + ["neither"], over)
        off_deg = np.abs(angles_deg)
        median_deg, within = float(np.median(off_deg)), int(np.sum(off_deg <= RUN_UP_TURN_DEG))
        result["run_up_angle"] = {"episodes": len(off_deg), "median_abs_deg": median_deg,
                                  f"within_{RUN_UP_TURN_DEG:.0f}_deg": within, "per_episode_deg": angles_deg}
        print(f"\nslide_block_to_target, the run-up keyframe's direction from the block against the expert's line: "
              f"median {median_deg:.0f} deg off, within {RUN_UP_TURN_DEG:.0f} deg in {within} of {len(off_deg)} episodes")
    write_result(args.out, result)
    return result


if __name__ == "__main__":
    main()
