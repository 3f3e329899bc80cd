"""`rvt-ros eval` in process: an untrained checkpoint through EpisodeRunner over SimEnv, the table /
JSON / bar chart with the expert and replay baselines, training-seed overlap refused, the curve."""
from __future__ import annotations

import json
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import pytest

from rvt_ros.benchmarks.probes import expert_first, grounding, replay_episode
from rvt_ros.episode.loop import failure_kind
from rvt_ros.learning import evaluate as E
from rvt_ros.learning.evaluate import episodes as evaluate_episodes
from rvt_ros.learning.evaluate import run as evaluate_run

CAMERAS = ["front"]


def make_checkpoint(path: Path, training: dict | None = None, cameras=CAMERAS) -> Path:
    from rvt_ros.policy.agent import Agent
    from rvt_ros.policy.checkpoint import save_checkpoint

    agent = Agent.untrained("cpu", seed=0)
    return save_checkpoint(path, agent.model, agent.checkpoint_config(cameras=list(cameras), preset="cpu", training=training or {}))


def make_episode_bag(root: Path, task: str, variation: int, seed: int) -> Path:
    """A real (tiny) bag folder that records one training episode, as generate / the recorder name it."""
    from rvt_ros.data import messages as M
    from rvt_ros.data.bag import EPISODE_KEY, BagWriter

    ep = {"task": task, "variation": variation, "seed": seed, "description": "x", "bodies": [], "success": True, "stamp": 1.0,
          "start_stamp": 0.0}
    path = root / f"{task}_v{variation}_s{seed}_t0.000"
    with BagWriter(path, custom_data={EPISODE_KEY: json.dumps(ep)}) as bag:
        M.add_standard_topics(bag)
        M.write_json(bag, "/sim/episode", ep, 1)
    return path


@pytest.fixture(scope="module")
def trained_on(tmp_path_factory):
    root = tmp_path_factory.mktemp("ckpt")
    bags = root / "bags"
    make_episode_bag(bags, "stack_blocks", 0, 3)
    make_episode_bag(bags, "stack_blocks", 1, 4)
    ckpt = make_checkpoint(root / "checkpoint", {"step": 10, "samples_seen": 80, "data": {"data": [str(bags)]}})
    return ckpt, bags


def test_training_seeds_come_from_the_training_bags(trained_on):
    ckpt, bags = trained_on
    config = json.loads((ckpt / "config.json").read_text())
    seeds, source = E.training_seeds(config)
    assert seeds == {("stack_blocks", 3), ("stack_blocks", 4)} and "training bags" in source
    assert E.training_seeds({"training": {"data": {"episodes": [{"task": "open_drawer", "variation": 0, "seed": 7}]}}})[0] == {("open_drawer", 7)}
    assert E.training_seeds({"training": {}})[0] is None


def test_overlapping_seeds_are_refused(trained_on, tmp_path, capsys):
    ckpt, _ = trained_on
    rc = E.main(["--checkpoint", str(ckpt), "--tasks", "stack_blocks", "--episodes", "3", "--seeds", "2", "--out", str(tmp_path / "e"),
                 "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and "overlap the training seeds" in err and "('stack_blocks', 3)" in err and "('stack_blocks', 4)" in err
    assert not (tmp_path / "e" / "eval.json").exists()


def test_untrained_checkpoint_writes_the_table_json_and_chart(trained_on, tmp_path):
    ckpt, _ = trained_on
    out = tmp_path / "eval"
    rc = E.main(["--checkpoint", str(ckpt), "--tasks", "stack_blocks", "--variations", "0", "--episodes", "1", "--seeds", "1000",
                 "--max-steps", "2", "--camera-size", "64", "--out", str(out), "--threads", "1", "--no-progress"])
    assert rc == 0
    s = json.loads((out / "eval.json").read_text())
    assert s["seed_check"].startswith("disjoint from 2 training")
    assert s["seed_ranges"] == {"train": 1}  # seed 1000: a train-range scene the checkpoint was not trained on
    (ep,) = s["episodes"]
    assert (ep["task"], ep["variation"], ep["seed"], ep["mode"]) == ("stack_blocks", 0, 1000, "inprocess")
    assert E.EpisodeRecord.from_dict(ep).to_dict() == ep  # one record type, one serialization
    assert 1 <= ep["steps"] <= 2 and ep["first_action"] is not None and len(ep["first_action"]["position"]) == 3
    assert ep["command"] == "stack 2 red blocks" and isinstance(ep["success"], bool)
    assert len(ep["keyframes"]) == ep["steps"] and ep["keyframes"][0]["position"] == pytest.approx(ep["first_action"]["position"], abs=6e-4)
    assert 0.0 <= ep["keyframes"][0]["confidence"] <= 1.0
    assert ep["object_joints"] == {}  # stack_blocks has no articulated props
    assert s["failures"] == ([] if ep["success"] else [{"reason": failure_kind(ep["reason"]), "episodes": 1, "tasks": {"stack_blocks": 1}}])
    row = s["rows"][0]
    assert row["task"] == "stack_blocks" and row["episodes"] == 1 and row["success"] == float(ep["success"])
    assert row["expert"] == 1.0 and row["replay"] in (0.0, 1.0) and row["std"] == 0.0  # the expert solves seed 1000
    md = (out / "eval.md").read_text()
    assert "| stack_blocks | 1 |" in md and "expert" in md and "replay baseline" in md
    png = (out / "eval.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000
    cached = json.loads((out / "baselines.json").read_text())
    assert list(cached["episodes"]) == [json.dumps(["stack_blocks", 0, 1000])]


def test_failures_grouped_by_kind_of_reason():
    recs = [{"task": t, "success": ok, "reason": why} for t, ok, why in [
        ("a", False, "executor failed: target height -0.007 m is below the table (min -0.005 m)"),
        ("b", False, "executor failed: target height -0.012 m is below the table (min -0.005 m)"),
        ("b", False, "max_steps: 25 keyframes without success"), ("b", False, "max_steps: 25 keyframes without success"),
        ("b", False, "max_steps: 25 keyframes without success"), ("a", True, "task succeeded")]]
    rows = E.failure_rows(recs)
    assert rows == [{"reason": "max_steps: # keyframes without success", "episodes": 3, "tasks": {"b": 3}},
                    {"reason": "executor failed: target height # m is below the table (min # m)", "episodes": 2, "tasks": {"a": 1, "b": 1}}]
    md = E.markdown([], "t", "x", rows)
    assert "| max_steps: # keyframes without success | 3 | b 3 |" in md


def test_std_over_seed_groups_and_repeats():
    cfg = E.EvalConfig(checkpoint=None, tasks=["a", "b"], episodes=4, groups=2)
    recs = [{"task": t, "variation": 0, "seed": s, "repeat": 0, "success": ok, "steps": 1}
            for t, s, ok in [("a", 0, True), ("a", 1, True), ("a", 2, False), ("a", 3, False),
                             ("b", 0, True), ("b", 1, True), ("b", 2, True), ("b", 3, True)]]
    rows = E.task_rows(recs, None, cfg)
    assert [r["task"] for r in rows] == ["a", "b", "mean"]
    assert rows[0]["success"] == 0.5 and rows[0]["std"] == pytest.approx(0.5)  # groups {1, 1} and {0, 0}
    assert rows[1]["std"] == 0.0 and rows[2]["success"] == 0.75 and rows[2]["std"] == pytest.approx(0.25)
    rep = E.EvalConfig(checkpoint=None, tasks=["stack_blocks"], episodes=2, repeats=2, seed_start=10, variations=[0])
    assert [(s, r) for _, _, s, r in rep.scenes()] == [(10, 0), (11, 0), (12, 1), (13, 1)]


def test_curve_over_intermediate_checkpoints(tmp_path):
    run = tmp_path / "run"
    for step in (5, 10):
        make_checkpoint(run / "checkpoints" / f"step_{step:07d}", {"step": step, "samples_seen": 8 * step})
    out = tmp_path / "curve"
    args = ["--curve", str(run), "--tasks", "stack_blocks", "--variations", "0", "--episodes", "1", "--seeds", "2000",
            "--max-steps", "1", "--camera-size", "48", "--baselines", "none", "--out", str(out), "--threads", "1", "--no-progress"]
    assert E.main(args) == 0
    c = json.loads((out / "curve.json").read_text())
    assert [p["samples_seen"] for p in c["points"]] == [40, 80] and all(p["success"] in (0.0, 1.0) for p in c["points"])
    assert (out / "curve.png").read_bytes()[:4] == b"\x89PNG"
    assert (out / "step_0000005" / "eval.json").exists() and (out / "step_0000010" / "eval.md").exists()
    # a rerun reuses the finished evaluations, and a changed scene set is evaluated afresh
    stamp = (out / "step_0000010" / "eval.json").stat().st_mtime_ns
    assert E.main(args) == 0 and (out / "step_0000010" / "eval.json").stat().st_mtime_ns == stamp
    assert json.loads((out / "curve.json").read_text())["points"] == c["points"]
    sub = E.EvalConfig(**{**json.loads((out / "step_0000010" / "eval.json").read_text())["config"]})
    assert E.finished_evaluation(sub) is not None
    assert E.finished_evaluation(E.EvalConfig(**{**asdict(sub), "seed_start": 3000})) is None
    # the checkpoint decides from one copy: asking for that (or the checkpoint's) reuses it, 3 copies do not
    assert sub.test_time_shifts == 1
    assert E.finished_evaluation(E.EvalConfig(**{**asdict(sub), "test_time_shifts": None})) is not None
    assert E.finished_evaluation(E.EvalConfig(**{**asdict(sub), "test_time_shifts": 3})) is None
    # the same for the precision: the checkpoint's (fp32, no inference section) is what the summary says
    assert sub.precision == "fp32"
    assert E.finished_evaluation(E.EvalConfig(**{**asdict(sub), "precision": None})) is not None
    assert E.finished_evaluation(E.EvalConfig(**{**asdict(sub), "precision": "bf16"})) is None
    # a summary written before the field existed ran with one copy
    done = json.loads((out / "step_0000010" / "eval.json").read_text())
    del done["config"]["test_time_shifts"]
    (out / "step_0000010" / "eval.json").write_text(json.dumps(done))
    assert E.finished_evaluation(sub) is not None


def test_workers_give_the_same_episodes_and_baselines_as_one_process(trained_on, tmp_path, monkeypatch):
    ckpt, _ = trained_on
    common = ["--checkpoint", str(ckpt), "--tasks", "open_drawer", "--episodes", "2", "--seeds", "1000", "--max-steps", "2",
              "--camera-size", "64", "--threads", "1", "--no-progress"]
    assert E.main([*common, "--out", str(tmp_path / "one")]) == 0

    def no_model_here(config):
        raise AssertionError("with --workers the main process builds no model")

    for module in (evaluate_run, evaluate_episodes):  # the spawned workers import their own
        monkeypatch.setattr(module, "load_agent", no_model_here)
    assert E.main([*common, "--workers", "2", "--out", str(tmp_path / "two")]) == 0
    one, two = (json.loads((tmp_path / d / "eval.json").read_text()) for d in ("one", "two"))
    assert [e["seed"] for e in two["episodes"]] == [1000, 1001]  # scene order, whichever worker finished first
    for a, b in zip(one["episodes"], two["episodes"]):  # bit for bit, though each process ran other scenes before
        assert (a["seed"], a["success"], a["steps"]) == (b["seed"], b["success"], b["steps"])
        assert (a["keyframes"], a["object_joints"]) == (b["keyframes"], b["object_joints"])
    assert [(r["expert"], r["replay"]) for r in one["rows"]] == [(r["expert"], r["replay"]) for r in two["rows"]]
    assert json.loads((tmp_path / "two" / "baselines.json").read_text())["episodes"].keys() == \
        json.loads((tmp_path / "one" / "baselines.json").read_text())["episodes"].keys()


SHIPPED = Path(__file__).parents[1] / "checkpoints" / "rvt_suite_cpu"


@pytest.fixture(scope="module")
def grounding_eval(tmp_path_factory):
    """An evaluation made here: the shipped checkpoint from its views alone, one scene each of the
    tasks grounding reads (two drawer tasks, the tap, the slide). Its successes are whatever they are."""
    out = tmp_path_factory.mktemp("grounding_eval")
    assert E.main(["--checkpoint", str(SHIPPED), "--tasks", "open_drawer", "put_item_in_drawer", "turn_tap", "slide_block_to_target",
                   "--episodes", "1", "--seeds", "100000", "--test-time-shifts", "1", "--threads", "1", "--baselines", "none",
                   "--no-progress", "--out", str(out)]) == 0
    return out / "eval.json"


@pytest.mark.timeout(600)
def test_grounding_table_of_an_evaluation_agrees_with_the_tasks_success(grounding_eval, tmp_path):
    """rvt_ros.benchmarks.probes.grounding on an eval.json: every success moved the asked part (the
    tasks' predicates demand it), every episode lands in one cell, and the JSON matches."""
    eval_json = grounding_eval
    result = grounding.main([str(eval_json), "--out", str(tmp_path / "g.json")])
    episodes = json.loads(eval_json.read_text())["episodes"]
    assert set(result["moved"]) == {"open_drawer", "put_item_in_drawer", "turn_tap"} and result["first_grasp"] == {}
    assert result["first_push"] is None  # without --grasps no scene is rebuilt
    for task, row in result["moved"].items():
        mine = [e for e in episodes if e["task"] == task]
        cells = [(asked, moved, c) for asked, r in row["table"].items() for moved, c in r.items()]
        assert sum(c["episodes"] for *_, c in cells) == row["episodes"] == len(mine)
        assert sum(c["successes"] for a, m, c in cells if a == m) == sum(e["success"] for e in mine)
        assert sum(c["successes"] for a, m, c in cells if a != m) == 0
        assert row["as_asked"] >= sum(e["success"] for e in mine)
    assert json.loads((tmp_path / "g.json").read_text())["moved"] == json.loads(json.dumps(result["moved"]))


@pytest.mark.timeout(600)
def test_grounding_first_grasps_of_an_evaluation_land_on_handles(grounding_eval, tmp_path):
    """--grasps rebuilds each drawer scene: a successful episode's first grasp is on the asked handle."""
    eval_json = grounding_eval
    result_all = grounding.main([str(eval_json), "--grasps"])
    result = result_all["first_grasp"]
    episodes = json.loads(eval_json.read_text())["episodes"]
    for task in ("open_drawer", "put_item_in_drawer"):
        table = result[task]["table"]
        assert sum(c["episodes"] for r in table.values() for c in r.values()) == sum(e["task"] == task for e in episodes)
        on_asked = sum(table[d].get(d, {"successes": 0})["successes"] for d in table)
        assert on_asked >= 0.8 * sum(e["success"] for e in episodes if e["task"] == task)
    slide = result_all["first_push"]["table"]
    slides = [e for e in episodes if e["task"] == "slide_block_to_target"]
    assert sum(c["episodes"] for r in slide.values() for c in r.values()) == len(slides)
    assert result_all["run_up_angle"]["episodes"] == len(slides)
    # slide episodes alone: the slide tables, no drawer or tap ones
    alone = tmp_path / "slide.json"
    alone.write_text(json.dumps({"episodes": slides}))
    only = grounding.main([str(alone), "--grasps"])
    assert only["moved"] == {} and only["run_up_angle"] == result_all["run_up_angle"]


@pytest.mark.timeout(300)
def test_grounding_names_the_target_a_slide_run_up_sets_up_a_push_towards():
    """The expert's first keyframe stops over the asked target, and its run-up (the keyframe after,
    before the descent) aims at it; a run-up at the other target's run-up point aims at that
    target; one over the block at neither; a first keyframe at a run-up point stops over no target."""
    from rvt_ros.sim.tasks import get_task

    for seed in (5, 6):
        variation = seed % 4
        scene, state = grounding.Scenes()("slide_block_to_target", variation, seed)
        colors = {b.name: b.attrs["color"] for b in scene.bodies if b.kind == "target"}
        asked, other = colors["target"], colors["distractor_target"]
        keyframes = get_task("slide_block_to_target").expert(scene, state)
        expert = {"variation": variation, "keyframes": [{"position": k.position.tolist()} for k in keyframes]}
        assert grounding.run_up_keyframe(expert) is expert["keyframes"][1]
        assert grounding.push_aimed(expert, state, colors) == (asked, asked)
        assert grounding.first_stop_over(expert, state, colors) == (asked, asked)

        def episode(*xys):  # stops 12 cm up, then down at the last one
            return {"variation": variation,
                    "keyframes": [{"position": [*xy, 0.12]} for xy in xys] + [{"position": [*xys[-1], 0.02]}]}

        assert grounding.push_aimed(episode(grounding.run_up_xy(state, "distractor_target")), state, colors) == (asked, other)
        assert grounding.push_aimed(episode(state.poses["block"][0][:2]), state, colors) == (asked, "neither")
        assert grounding.run_up_angle_deg(expert, state) == pytest.approx(0.0, abs=1e-6)
        block = np.asarray(state.poses["block"][0][:2])
        c, s = np.cos(np.radians(30)), np.sin(np.radians(30))
        turned = block + np.array([[c, -s], [s, c]]) @ (grounding.run_up_xy(state, "target") - block)
        assert grounding.run_up_angle_deg(episode(turned), state) == pytest.approx(30.0, abs=1e-6)
        assert grounding.first_stop_over(episode(turned), state, colors) == (asked, "neither")
        over_other = episode(state.poses["distractor_target"][0][:2], grounding.run_up_xy(state, "target"))
        assert grounding.first_stop_over(over_other, state, colors) == (asked, other)
        assert grounding.run_up_keyframe(over_other) is over_other["keyframes"][1]
        assert grounding.push_aimed(over_other, state, colors) == (asked, asked)


@pytest.mark.timeout(300)
def test_replay_episode_reproduces_an_evaluation_episode(tmp_path):
    """rvt_ros.benchmarks.probes.replay_episode replays an eval.json episode of the shipped model keyframe for
    keyframe, with each keyframe's executor outcome, joint motion and prop joints. The evaluation
    runs here: on another CPU, other kernels can move a heatmap's peak by a pixel (about 6 mm)."""
    replay = replay_episode
    ckpt = SHIPPED
    assert E.main(["--checkpoint", str(ckpt), "--tasks", "open_drawer", "--episodes", "1", "--seeds", "100000",
                   "--threads", "1", "--baselines", "none", "--no-progress", "--out", str(tmp_path / "e")]) == 0
    eval_json = tmp_path / "e" / "eval.json"
    out = replay.main(["--checkpoint", str(ckpt), "--task", "open_drawer", "--seed", "100000",
                       "--eval-json", str(eval_json), "--out", str(tmp_path / "r.json")])
    (recorded,) = json.loads(eval_json.read_text())["episodes"]
    assert out["differs_from_eval"] is None and out["outcome"] == recorded["outcome"]
    assert len(out["keyframes"]) == recorded["steps"]
    rows = out["keyframes"]
    assert [r["step"] for r in rows] == list(range(recorded["steps"]))
    assert all(r["state"] == "succeeded" and r["moved_rad"] == pytest.approx(r["planned_rad"], abs=0.05) for r in rows)
    assert rows[-1]["props"] == pytest.approx(recorded["object_joints"], abs=1e-3)
    assert json.loads((tmp_path / "r.json").read_text())["keyframes"] == json.loads(json.dumps(rows))


@pytest.mark.timeout(300)
def test_expert_first_plays_the_experts_keyframes_then_the_policys(one_torch_thread):
    """rvt_ros.benchmarks.probes.expert_first: with K = all 5 of the slide expert's keyframes the episode is the
    expert's and succeeds at its push (4 keyframes, before the retreat); with K = 1 it starts with
    the same keyframe and the policy goes on."""
    ckpt = SHIPPED
    out = expert_first.main(["--checkpoint", str(ckpt), "--task", "slide_block_to_target", "--episodes", "1",
                             "--seeds", "100000", "--expert-keyframes", "5", "1"])
    whole, first = out["episodes"]
    assert (whole["expert_keyframes"], first["expert_keyframes"]) == (5, 1)
    assert whole["success"] and whole["steps"] == 4 and out["success"]["5"] == 1.0
    assert all(k["confidence"] is None for k in whole["keyframes"])  # the expert has no confidence
    assert first["keyframes"][0] == whole["keyframes"][0]
    assert first["steps"] >= 2 and first["keyframes"][1]["confidence"] is not None  # the policy's keyframe


def test_a_ros_record_leaves_out_what_only_the_simulator_knows():
    r = E.EpisodeRecord("turn_tap", 1, 100001, 0, "ros", "turn the left tap", True, "task succeeded", 3, None, 12.5)
    d = r.to_dict()
    assert d["outcome"] == "succeeded" and list(d)[:8] == ["task", "variation", "seed", "repeat", "mode", "command", "success", "outcome"]
    assert not {"keyframes", "object_joints", "sim_s", "decision_latency_s"} & set(d)
    assert E.EpisodeRecord.from_dict(d) == r



def test_in_process_episodes_refuse_what_policy_node_refuses(one_torch_thread):
    """The in-process evaluation runs policy_node's command check first: a command naming a drawer in
    a scene without one is a failed episode with the reason and no keyframe, unless the check is off."""
    from rvt_ros.episode.sim_env import SimEnv
    from rvt_ros.policy.agent import Agent

    agent = Agent.load(SHIPPED, "fp32", 1)
    env = SimEnv("stack_blocks", 0, 100000)
    try:
        config = E.EvalConfig(checkpoint=str(SHIPPED), tasks=["stack_blocks"], command="open the left drawer", max_steps=1)
        refused = evaluate_episodes.run_policy_episode(env, agent, config, "stack_blocks", 0, 100000, 0, 0)
        assert not refused["success"] and refused["steps"] == 0 and refused["reason"].startswith("refused: ")
        assert "drawer" in refused["reason"]
        unchecked = evaluate_episodes.run_policy_episode(env, agent, replace(config, refuse_ungrounded=False), "stack_blocks", 0, 100000, 0, 0)
        assert unchecked["steps"] == 1 and not unchecked["reason"].startswith("refused")
        assert unchecked["acted_on"] == "open the left drawer"  # what the check refuses is acted on as sent when it is off
        env.reset("stack_blocks", 0, 100000)
        canonical = env.description()  # "stack N COLOUR blocks"
        typed = canonical.replace("stack", "build a tower of", 1) + ", one on another"
        other_words = evaluate_episodes.run_policy_episode(env, agent, replace(config, command=typed), "stack_blocks", 0, 100000, 0, 0)
        assert other_words["command"] == typed and other_words["acted_on"] == canonical and other_words["steps"] == 1
        as_typed = evaluate_episodes.run_policy_episode(env, agent, replace(config, command=typed, nearest_trained_command=False),
                                                        "stack_blocks", 0, 100000, 0, 0)
        assert as_typed["acted_on"] == typed
    finally:
        env.close()
