"""The command check (rvt_ros.policy.grounding) on a small language record, with the real MiniLM."""
from __future__ import annotations

import json
import shutil

import pytest

from rvt_ros.learning.evaluate import grounding as tool
from rvt_ros.policy.grounding import Grounding, SceneObjects
from rvt_ros.policy.shipped import default_checkpoint
from rvt_ros.policy.text import MiniLMEncoder

RECORD = {
    "commands": [
        {"task": "open_drawer", "command": "open the left drawer", "wordings": ["open the left drawer", "slide the left drawer open"]},
        {"task": "turn_tap", "command": "turn the left tap clockwise", "wordings": ["turn the left tap clockwise"]},
        {"task": "turn_tap", "command": "turn the left tap anticlockwise", "wordings": ["turn the left tap anticlockwise"]},
        {"task": "push_buttons", "command": "push the red button, then the blue button", "wordings": ["push the red button, then the blue button"]},
        {"task": "push_buttons", "command": "push the blue button, then the red button", "wordings": ["push the blue button, then the red button"]},
        {"task": "push_buttons", "command": "push the blue button", "wordings": ["push the blue button"]},
        {"task": "place_in_tray", "command": "put the red block in the tray", "wordings": ["put the red block in the tray",
                                                                                         "move the red block into the grey tray"]},
    ],
    "scenes": {"open_drawer": {"kinds": ["cabinet"], "colors": [], "free_colors": []},
               "turn_tap": {"kinds": ["tap"], "colors": ["silver"], "free_colors": []},
               "push_buttons": {"kinds": ["button"], "colors": ["red", "blue", "lime"], "free_colors": []},
               "place_in_tray": {"kinds": ["block", "tray"], "colors": ["red", "blue"], "free_colors": ["grey"]}},
    "min_similarity": 0.5,
}
TAP_SCENE = SceneObjects(frozenset({"tap", "block"}), frozenset({"silver"}))
TRAY_SCENE = SceneObjects(frozenset({"tray", "block"}), frozenset({"red", "blue"}))


@pytest.fixture(scope="module")
def grounding():
    return Grounding(RECORD, MiniLMEncoder())


def test_a_trained_command_in_other_words_is_taken_in_a_scene_that_holds_its_objects(grounding):
    v = grounding.check("please pull the left drawer out", None)
    assert v.ok and v.task == "open_drawer" and v.similarity >= 0.5
    v = grounding.check("Move the red block into the grey tray.", TRAY_SCENE)
    assert v.ok and v.task == "place_in_tray"  # grey names the tray, which has no colour of its own


def test_what_cannot_be_grounded_is_refused_with_the_reason(grounding):
    assert "matches no task" in grounding.check("make me a sandwich", TAP_SCENE).reason
    v = grounding.check("open the left drawer", TAP_SCENE)
    assert not v.ok and "no cabinet" in v.reason
    v = grounding.check("put the magenta block in the tray", TRAY_SCENE)
    assert not v.ok and "no magenta object" in v.reason
    assert grounding.check("put the magenta block in the tray", None).ok  # a world that names nothing: no scene check
    for bad, why in (("", "empty"), ("x" * 300, "too long"), ("tap\x07", "non-printable")):
        v = grounding.check(bad, TAP_SCENE)
        assert not v.ok and why in v.reason and v.similarity is None
    assert [v.ok for v in grounding.check_many(["open the left drawer", "", "sing"], [None, None, None])] == [True, False, False]


def test_a_command_is_acted_on_as_the_nearest_trained_command_with_its_slot_words(grounding):
    """Slot words (the words that tell a task's commands apart) in their order pick the trained command;
    a combination no trained command has is acted on as typed."""
    assert grounding.slot_words["push_buttons"] == {"red", "blue"}  # "then" only orders them
    assert grounding.slot_words["turn_tap"] == {"clockwise", "anticlockwise"}
    acted = lambda text: grounding.check(text, None).trained_command  # noqa: E731
    assert acted("first the red button, next the blue button") == "push the red button, then the blue button"
    assert acted("the blue button and after that the red one") == "push the blue button, then the red button"
    assert acted("hit the blue button") == "push the blue button"
    assert acted("rotate the left faucet counter-clockwise") == "turn the left tap anticlockwise"  # the generator's synonym
    assert acted("give the left tap a clockwise twist") == "turn the left tap clockwise"
    assert acted("put the red block into the grey tray") == "put the red block in the tray"  # grey: the tray's own colour
    assert acted("push the lime button") is None  # a trained colour of the scenes, in no trained command
    assert acted("press the blue button, then the red button, then the blue button") == "push the blue button, then the red button"
    assert acted("push the purple button") is None  # a colour the task's scenes never had
    _, sims = grounding.compare(["hit the blue button"])[0]
    assert grounding.trained_command("hit the blue button", sims, TAP_SCENE) is None  # no button in the scene
    assert grounding.interpret("hit the blue button") == (None, "push the blue button")
    assert grounding.interpret("push the lime button") == (None, "push the lime button")
    assert grounding.interpret("hit the blue button", nearest_trained=False) == (None, "hit the blue button")
    reason, words = grounding.interpret("open the left drawer", TAP_SCENE)
    assert "no cabinet" in reason and words == "open the left drawer"
    assert grounding.interpret("open the left drawer", TAP_SCENE, refuse=False) == (None, "open the left drawer")


def test_scene_objects_come_from_the_sim_episode():
    episode = {"bodies": [{"name": "tap", "kind": "tap"}, {"name": "distractor", "kind": "block", "color": "silver"}]}
    assert SceneObjects.from_episode(episode) == TAP_SCENE
    assert SceneObjects.from_episode({"bodies": []}) is None and SceneObjects.from_episode(None) is None


@pytest.mark.timeout(300)
def test_eval_grounding_tunes_on_validation_writes_the_threshold_and_refuses_to_tune_on_test(tmp_path):
    checkpoint = tmp_path / "checkpoint"
    shutil.copytree(default_checkpoint()[0], checkpoint)
    config = json.loads((checkpoint / "config.json").read_text())
    config.pop("language")
    (checkpoint / "config.json").write_text(json.dumps(config))
    assert tool.main(["--checkpoint", str(checkpoint), "--out", str(tmp_path / "a")]) == 2  # no record, no --add-record
    assert tool.main(["--checkpoint", str(checkpoint), "--split", "test", "--tune", "--out", str(tmp_path / "b")]) == 2
    assert tool.main(["--checkpoint", str(checkpoint), "--add-record", "--tune", "--out", str(tmp_path / "c")]) == 0
    record = json.loads((checkpoint / "config.json").read_text())["language"]
    result = json.loads((tmp_path / "c" / "grounding.json").read_text())
    groundable = [r["similarity"] for r in result["results"] if r["kind"] != "ungroundable"]
    assert record["min_similarity"] == pytest.approx(min(groundable) - tool.MARGIN, abs=1e-3)
    assert result["summary"]["held-out"]["refused"] == 0 and result["summary"]["canonical"]["refused"] == 0
    assert result["summary"]["ungroundable"]["of"] == len(tool.ungroundable_commands("validation"))
    assert (tmp_path / "c" / "grounding.png").stat().st_size > 5000


def test_trained_command_probe_counts_training_draws_of_the_shipped_checkpoint(tmp_path):
    """rvt_ros.benchmarks.probes.trained_command_probe: one training draw per trained variation, almost
    all acted on as their own canonical command."""
    from rvt_ros.benchmarks.probes import trained_command_probe

    assert trained_command_probe.main(["--draws", "1", "--out", str(tmp_path / "probe.json")]) == 0
    out = json.loads((tmp_path / "probe.json").read_text())
    counts = out["counts"]["all"]
    assert sum(counts.values()) == len(json.loads((default_checkpoint()[0] / "config.json").read_text())["language"]["commands"])
    assert counts["canonical"] >= 0.95 * sum(counts.values()) and len(out["misses"]) == sum(counts.values()) - counts["canonical"]
