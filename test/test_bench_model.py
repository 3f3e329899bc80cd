"""rvt-ros bench model's checkpoint rows: the model stage of the shipped checkpoint's decision."""
from rvt_ros.benchmarks.model import _checkpoint_job
from rvt_ros.policy.precision import native_bf16
from rvt_ros.policy.shipped import default_checkpoint


def test_checkpoint_row_times_the_model_stage_with_the_asked_copies():
    path, _ = default_checkpoint()
    row = _checkpoint_job(str(path), 1, 1, 2)
    assert row["checkpoint"] == path.name and row["copies"] == 1 and row["repeats"] == 2
    assert row["precision"] == ("bf16" if native_bf16("cpu") else "fp32")  # the checkpoint's "auto", as policy_node runs it
    assert 0 < row["model_min_ms"] <= row["model_ms"]
