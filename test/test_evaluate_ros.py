"""`rvt-ros eval --ros --compare`: the same episodes through the node graph (sim, camera, fusion,
executor and policy_node as processes) and in process agree on the first action (same seed, same
untrained checkpoint)."""
from __future__ import annotations

import json

import pytest
from test_evaluate import make_checkpoint

from rvt_ros.ros import eval_client


@pytest.mark.slow
@pytest.mark.ci
@pytest.mark.timeout(900)
def test_ros_and_in_process_agree_on_the_first_action(ros_env, tmp_path):
    ckpt = make_checkpoint(tmp_path / "checkpoint", cameras=["front"])
    out = tmp_path / "eval"
    # two scenes: the second goes through sim_node's parameters + /sim/reset in the running graph
    rc = eval_client.main(["--checkpoint", str(ckpt), "--tasks", "stack_blocks", "--variations", "0", "--episodes", "2", "--seeds", "1000",
                 "--max-steps", "1", "--baselines", "none", "--ros", "--compare", "--out", str(out), "--threads", "1", "--no-progress"])
    assert rc == 0
    s = json.loads((out / "eval.json").read_text())
    assert [e["mode"] for e in s["episodes"]] == ["ros", "ros"] and [e["seed"] for e in s["episodes"]] == [1000, 1001]
    assert [e["mode"] for e in s["inprocess_episodes"]] == ["inprocess", "inprocess"]
    assert all(e["first_action"] is not None for e in s["episodes"] + s["inprocess_episodes"])
    ag = s["agreement"]
    assert len(ag["episodes"]) == 2
    # the same scene, observed at rest by the same fusion and renderer code, through the same model
    assert ag["max_position_m"] < 0.01, ag
    assert ag["max_rotation_deg"] < 5.1, ag  # at most one 5-degree bin
    assert ag["first_action_flags_agree"] == 1.0 and ag["outcome_agreement"] == 1.0
    # the two scenes differ, so their first actions are not trivially identical inputs
    assert s["episodes"][0]["first_action"]["observation_stamp"] != s["episodes"][1]["first_action"]["observation_stamp"]
