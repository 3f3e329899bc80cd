"""Wording families for training, the held-out wordings for evaluation, and the wall between them."""
from __future__ import annotations

import configparser
import json
import re
from pathlib import Path

import numpy as np
import pytest

from rvt_ros.learning.evaluate.config import EvalConfig
from rvt_ros.learning.evaluate.grounding import ungroundable_commands
from rvt_ros.learning.evaluate.held_out import held_out_wordings, tasks_with_held_out
from rvt_ros.learning.train import TrainConfig, wording_families
from rvt_ros.policy.wordings import WordingConfig, WordingFamilies, load_wordings, rewrite
from rvt_ros.sim import tasks as registry

ROOT = Path(__file__).resolve().parents[1]


def _norm(text: str) -> str:
    return " ".join(re.findall(r"[a-z0-9']+", text.lower()))


def _variations():
    for task in registry.task_names():
        t = registry.get_task(task)
        for v in range(t.num_variations()):
            yield task, v, t.descriptions(v)


def test_every_variation_has_held_out_validation_and_test_wordings_apart_from_its_templates():
    assert tasks_with_held_out() == sorted(registry.task_names())
    for task, _, descriptions in _variations():
        validation = held_out_wordings(task, descriptions[0], "validation")
        test = held_out_wordings(task, descriptions[0], "test")
        assert len(validation) >= 3 and len(test) >= 4
        assert not {_norm(w) for w in validation} & {_norm(w) for w in test}
        assert not {_norm(w) for w in validation + test} & {_norm(d) for d in descriptions}, task
    with pytest.raises(KeyError):
        held_out_wordings("open_drawer", "close the left drawer")


def test_no_training_draw_is_a_held_out_wording():
    held = {_norm(w) for task, _, d in _variations() for s in ("validation", "test") for w in held_out_wordings(task, d[0], s)}
    rng = np.random.default_rng(0)
    for task, _, descriptions in _variations():
        families = WordingFamilies()
        families.add(descriptions[0], descriptions[1:])
        draws = {_norm(families.draw(descriptions[0], rng)) for _ in range(60)}
        assert not draws & held, (task, draws & held)


def test_no_training_module_reads_the_held_out_files():
    """The import contract (checked by test_architecture's import-linter run) and no file name in training code."""
    contracts = configparser.ConfigParser()
    contracts.read(ROOT / ".importlinter")
    wall = contracts["importlinter:contract:held-out-wordings"]
    assert "rvt_ros.learning.evaluate.held_out" in wall["forbidden_modules"]
    assert {"rvt_ros.learning.train", "rvt_ros.data", "rvt_ros.policy"} <= set(wall["source_modules"].split())
    for folder in ("rvt_ros/learning/train", "rvt_ros/data", "rvt_ros/policy", "rvt_ros/learning/generate.py"):
        for path in (ROOT / folder).rglob("*.py") if (ROOT / folder).is_dir() else [ROOT / folder]:
            text = path.read_text()
            assert "held_out_wordings" not in text and "ungroundable" not in text, path


def test_rewrites_keep_the_words_that_name_the_part_and_vary_the_rest():
    rng = np.random.default_rng(1)
    config = WordingConfig(synonym_p=1.0, frame_p=0.0, order_p=0.0, surface_p=0.0)
    assert rewrite("turn the left tap anticlockwise", rng, config) in (
        f"{v} the left faucet {d}" for v in ("rotate", "twist") for d in ("counterclockwise", "counter-clockwise"))
    draws = {rewrite("push the red button, then the lime button", rng) for _ in range(200)}
    assert all("red" in d.lower() and "lime" in d.lower() for d in draws)
    assert any(d.startswith("first ") for d in draws) and any(d.lower().startswith(("please", "could you")) for d in draws)
    assert len(draws) > 20


def test_wording_modes_and_a_users_file(tmp_path):
    families = WordingFamilies(config=WordingConfig(mode="canonical"))
    families.add("open the left drawer", ["slide the left drawer open"])
    assert families.draw("open the left drawer", np.random.default_rng(0)) == "open the left drawer"
    families.config = WordingConfig(mode="templates")
    assert {families.draw("open the left drawer", np.random.default_rng(k)) for k in range(20)} == {
        "open the left drawer", "slide the left drawer open"}
    with pytest.raises(ValueError, match="mode"):
        WordingConfig(mode="random")
    families.config = WordingConfig(mode="templates", canonical_p=0.75)
    kept = sum(families.draw("open the left drawer", np.random.default_rng(k)) == "open the left drawer" for k in range(400))
    assert 0.8 * 400 < kept < 0.93 * 400  # 0.75 kept, plus half of the other quarter drawn as the template itself
    with pytest.raises(ValueError, match="canonical_p"):
        WordingConfig(canonical_p=1.5)

    data = tmp_path / "bags"
    data.mkdir()
    (data / "wordings.yaml").write_text('"pick up the mug": ["grab the mug", "lift the cup"]\n')
    extra = tmp_path / "more.yaml"
    extra.write_text('"pick up the mug": ["raise the mug"]\n"wipe the table": ["clean the table"]\n')
    meta = {"task": "mug", "description": "pick up the mug", "descriptions": ["pick up the mug", "take the mug"]}
    families = wording_families([meta], TrainConfig(wordings_file=str(extra)), [data], log=lambda *a: None)
    assert families.family("pick up the mug") == ["pick up the mug", "take the mug", "grab the mug", "lift the cup", "raise the mug"]
    assert families.family("wipe the table") == ["wipe the table", "clean the table"]
    bad = tmp_path / "bad.yaml"
    bad.write_text('"pick up the mug": "grab the mug"\n')
    with pytest.raises(ValueError, match="list of strings"):
        load_wordings(bad)


def test_eval_sends_the_chosen_wordings():
    task, _, descriptions = next(_variations())
    assert EvalConfig().command_for(task, descriptions, 3) == descriptions[0]
    held = [EvalConfig(wordings="held-out").command_for(task, descriptions, k) for k in range(8)]
    assert held[:4] == held_out_wordings(task, descriptions[0], "test") and held[4:] == held[:4]
    assert EvalConfig(wordings="held-out-validation").command_for(task, descriptions, 0) == held_out_wordings(task, descriptions[0], "validation")[0]
    training = {EvalConfig(wordings="training").command_for(task, descriptions, k) for k in range(30)}
    assert len(training) > 5 and EvalConfig(wordings="training").command_for(task, descriptions, 7) in training


def test_the_ungroundable_sets_are_large_enough_and_disjoint():
    validation = {c["command"] for c in ungroundable_commands("validation")}
    test = ungroundable_commands("test")
    assert len(test) >= 50 and len(validation) >= 25
    assert not {c for c in validation if c.strip()} & {c["command"] for c in test}
    assert max(len(c["command"]) for c in test) >= 10_000 and any(not c["command"].strip() for c in test)
    assert all(c["scene"] in (None, *registry.task_names()) for c in test)


def test_eval_runs_side_by_side_count_successes_per_task(tmp_path):
    from rvt_ros.benchmarks.probes import eval_side_by_side

    for name, outcomes in (("a", [1, 1, 0]), ("b", [1, 0, 0])):
        (tmp_path / name).mkdir()
        episodes = [{"task": t, "success": bool(s)} for t, s in zip(("open_drawer", "open_drawer", "turn_tap"), outcomes)]
        (tmp_path / name / "eval.json").write_text(json.dumps({"episodes": episodes}))
    runs = eval_side_by_side.main([f"canonical={tmp_path / 'a'}", f"held-out={tmp_path / 'b'}", "--out", str(tmp_path / "s.png")])
    assert runs == {"canonical": {"open_drawer": (2, 2), "turn_tap": (0, 1)}, "held-out": {"open_drawer": (1, 2), "turn_tap": (0, 1)}}
    assert "**2/3 (67 %)** | **1/3 (33 %)**" in eval_side_by_side.markdown(runs)
    assert (tmp_path / "s.png").stat().st_size > 5000
