"""`rvt-ros bench decision`: the stages of a decision from /rvt/status and /fusion/status, their
summary, and the comparison of two settings in alternating graphs (one round through the real
sim_demo graph with the shipped checkpoint)."""
import json
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from rvt_ros.policy.precision import AVX2_KERNELS_ENV
from rvt_ros.ros.benchmarks.decision import KINDS, DecisionBenchConfig, compare_order, compare_rounds, frame_set_status, graph_env, run_medians, stage_row, summarize


def status(step, latency_s, **timings):
    return {"step": step, "decision_latency_s": latency_s, "timings": timings}


def test_cpu_isa_avx2_holds_the_graphs_kernels_to_avx2(monkeypatch):
    for name in AVX2_KERNELS_ENV:
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("RVT_ROS_PROBE", "kept")
    native, avx2 = graph_env(DecisionBenchConfig()), graph_env(DecisionBenchConfig(cpu_isa="avx2"))
    assert native["RVT_ROS_PROBE"] == avx2["RVT_ROS_PROBE"] == "kept" and not set(AVX2_KERNELS_ENV) & set(native)
    assert {k: avx2[k] for k in AVX2_KERNELS_ENV} == {"ATEN_CPU_CAPABILITY": "avx2", "ONEDNN_MAX_CPU_ISA": "AVX2", "MKL_ENABLE_INSTRUCTIONS": "AVX2"}


def test_a_decisions_stages_split_its_wait_and_transport_is_the_rest():
    s = status(1, 0.2, wait_views_s=0.05, capture_request_s=0.001, views_decode_s=0.002, model_s=0.1)
    fusion = {"assembly_ms": 6.0, "fuse_ms": 4.0, "render_ms": 10.0, "publish_ms": 3.0}
    camera = {"state_wait_ms": 5.0, "render_ms": 15.0, "publish_ms": 2.0}
    row = stage_row(s, fusion, camera)
    assert row["kind"] == "settled -> next action" and row["total"] == pytest.approx(200.0)
    assert row["model"] == pytest.approx(100.0) and row["views render"] == 10.0 and row["camera render"] == 15.0 and row["text"] is None
    assert row["transport"] == pytest.approx(50.0 - 1.0 - 5.0 - 15.0 - 2.0 - 6.0 - 4.0 - 10.0 - 3.0)
    alone = stage_row(status(0, 0.3, wait_views_s=0.05), None)  # neither /fusion/status nor /cameras/status of its frame set
    assert alone["kind"] == "command -> first action" and alone["views render"] is None and alone["camera render"] is None
    assert alone["transport"] == pytest.approx(50.0)


def test_the_frame_set_status_is_the_one_of_the_views_stamp_within_a_millisecond():
    fusion = {1.0: {"render_ms": 1.0}, 2.0: {"render_ms": 2.0}, None: {"render_ms": 9.0}}
    assert frame_set_status(fusion, 2.0004) == {"render_ms": 2.0}
    assert frame_set_status(fusion, 1.5) is None and frame_set_status(fusion, None) is None and frame_set_status({}, 1.0) is None


def test_the_summary_gives_median_and_90th_percentile_per_kind():
    rows = [stage_row(status(1, t, model_s=t / 2), None) for t in (0.1, 0.2, 0.3, 0.4)]
    table = summarize(rows)
    assert [(r["kind"], r["stat"]) for r in table] == [("settled -> next action", "median"), ("settled -> next action", "p90")]
    assert table[0]["total"] == 250.0 and table[0]["model"] == 125.0 and table[1]["total"] == pytest.approx(np.percentile([100, 200, 300, 400], 90))
    assert run_medians(rows) == {"command -> first action": None, "settled -> next action": pytest.approx(250.0)}


def test_a_comparison_alternates_the_settings_and_counts_the_rounds_b_wins():
    assert compare_order(3) == [(1, "A"), (1, "B"), (2, "B"), (2, "A"), (3, "A"), (3, "B")]
    runs = [{"round": r, "setting": s, "median_ms": {KINDS[1]: ms, KINDS[0]: None if s == "B" and r == 2 else 300.0}}
            for r, s, ms in ((1, "A", 160.0), (1, "B", 120.0), (2, "B", 150.0), (2, "A", 140.0), (3, "A", 170.0), (3, "B", 130.0))]
    table = compare_rounds(runs)
    settled = [r for r in table if r["kind"] == KINDS[1]]
    assert [(r["round"], r["B - A"], r["B faster"]) for r in settled] == [(1, -40.0, True), (2, 10.0, False), (3, -40.0, True), ("median", -40.0, "2 of 3")]
    assert (settled[-1]["A"], settled[-1]["B"]) == (160.0, 130.0)
    first = [r for r in table if r["kind"] == KINDS[0]]
    assert first[1]["B - A"] is None and first[-1]["B faster"] == "0 of 2"  # round 2's B had no such decision


@pytest.mark.slow
@pytest.mark.ci
def test_bench_decision_compares_two_settings_through_the_graph(ros_env, tmp_path):
    out = tmp_path / "bench"
    cmd = [sys.executable, "-m", "rvt_ros.cli", "bench", "decision", "--samples", "2", "--scenes", "turn_tap:1:100001", "--out", str(out),
           "--against", "policy_node.torch_threads:=1", "--rounds", "1", "--cpu-isa", "avx2"]
    result = subprocess.run(cmd, env=ros_env, capture_output=True, text=True, timeout=600)
    log = result.stdout + result.stderr
    assert result.returncode == 0, log[-4000:]
    data = json.loads((out / "decision_compare.json").read_text())
    assert [(r["round"], r["setting"]) for r in data["runs"]] == [(1, "A"), (1, "B")]
    a, b = data["runs"]
    assert b["against"] == ["policy_node.torch_threads:=1"] and b["inference"]["torch_threads"] == 1  # the override reached the graph
    assert a["against"] == [] and a["inference"]["torch_threads"] >= 1 and a["inference"]["precision"] == b["inference"]["precision"]
    for run in data["runs"]:  # --cpu-isa avx2 reached the policy: AVX2 kernels, and so fp32 under the checkpoint's "auto"
        assert (run["inference"]["cpu_capability"], run["inference"]["precision"]) == ("AVX2", "fp32"), run["inference"]
    assert data["cpu_isa"] == "avx2"
    for run in data["runs"]:
        assert sorted(d["kind"] for d in run["decisions"]) == sorted(KINDS)  # the command's decision, then one after settling
        for d in run["decisions"]:
            assert 0 < d["model"] < d["total"] and d["transport"] >= 0 and d["views render"] is not None, d
            assert d["camera render"] > 0 and d["camera state wait"] >= 0 and d["camera publish"] > 0, d  # the camera's own report
        assert all(v is not None and v > 0 for v in run["median_ms"].values())
    medians = [r for r in data["rows"] if r["round"] == "median"]
    assert [r["kind"] for r in medians] == list(KINDS) and all(r["B faster"] in ("0 of 1", "1 of 1") for r in medians)
    assert "B faster" in result.stdout and np.asarray(Image.open(out / "decision_compare.png"))[..., :3].std() > 5
