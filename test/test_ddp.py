"""Multi-process training through torch DDP: `torchrun --nproc_per_node 2` on CPU (gloo) runs the real
CLI; the replicas' parameters stay identical, and 2 processes x 2 samples train like 1 x 4."""
from __future__ import annotations

import hashlib
import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from test_dataset import record_expert_bag

from rvt_ros.learning import train as T


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    root = tmp_path_factory.mktemp("ddp_bags")
    for seed in (3, 5):
        record_expert_bag(root / f"stack_blocks_s{seed}", seed=seed, max_keyframes=3)
    return root

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _losses(out: Path) -> list[float]:
    return [r["total"] for r in map(json.loads, (out / "log.jsonl").read_text().splitlines()) if r["kind"] == "train"]


@pytest.mark.slow
@pytest.mark.ci
@pytest.mark.timeout(600)
def test_two_gloo_processes_keep_identical_replicas(bags, tmp_path):
    common = ["--data", str(bags), "--cache-dir", str(tmp_path / "cache"), "--steps", "3", "--batch-size", "4", "--seed", "2",
              "--lr", "1e-3", "--warmup-steps", "1", "--log-every", "1", "--eval-every", "3", "--checkpoint-every", "3",
              "--precision", "fp32"]
    # one process first (it also builds the sample cache both runs share)
    single = tmp_path / "single"
    assert T.main(common + ["--out", str(single), "--threads", "1"]) == 0
    ddp = tmp_path / "ddp"
    torchrun = Path(sys.executable).with_name("torchrun")
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run([str(torchrun), "--nproc_per_node", "2", "--master_addr", "127.0.0.1", "--master_port", str(_free_port()),
                           "-m", "rvt_ros.learning.train", *common, "--out", str(ddp), "--threads", "1"],
                          env=env, capture_output=True, text=True, timeout=500)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    replicas = json.loads((ddp / "replicas.json").read_text())
    assert replicas["world_size"] == 2 and replicas["step"] == 3
    assert replicas["max_abs_difference"] == 0.0 and replicas["sha256"][0] == replicas["sha256"][1]
    # rank 0's checkpoint is that replica
    from safetensors.torch import load_file

    from rvt_ros.policy.checkpoint import load_checkpoint

    model = load_checkpoint(ddp / "checkpoint").model
    flat = torch.cat([p.detach().float().reshape(-1) for p in model.parameters()])
    assert hashlib.sha256(flat.numpy().tobytes()).hexdigest() == replicas["sha256"][0]
    # the two ranks took the two halves of the same global batches: the same losses and weights as one process
    a, b = _losses(single), _losses(ddp)
    assert len(a) == len(b) == 3
    for x, y in zip(a, b):
        assert y == pytest.approx(x, rel=1e-4)
    sa, sb = load_file(str(single / "checkpoint" / "model.safetensors")), load_file(str(ddp / "checkpoint" / "model.safetensors"))
    assert max(float((sa[k] - sb[k]).abs().max()) for k in sa) < 1e-4
    assert _losses(ddp)[0] != _losses(ddp)[-1]
    assert "replicas: max parameter difference 0" in proc.stdout
