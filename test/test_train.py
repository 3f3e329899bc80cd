"""`rvt-ros train` on small real bags (the stack_blocks expert through the executor and physics, as
test_dataset records them): overfitting a repeated batch, checkpoints that an Agent loads and acts
with, determinism with --seed, --resume, the task-uniform sampler, configs and offline metrics."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from dataclasses import fields, replace
from pathlib import Path

import numpy as np
import pytest
import torch
from test_dataset import record_expert_bag

from rvt_ros.benchmarks.probes import augmentation_coverage, first_decision_probe, language_probe, rotation_probe
from rvt_ros.data.augmentation import AugmentationConfig
from rvt_ros.learning import train as T
from rvt_ros.learning.metrics import sample_errors, summarize
from rvt_ros.policy.checkpoint import CheckpointError
from rvt_ros.policy.mvt import MVTOutput
from rvt_ros.policy.precision import AVX2_KERNELS_ENV, resolve_precision
from rvt_ros.policy.rotation import euler_deg_to_quat, flip_about_tool_z, quat_to_bins

CONFIGS = Path(__file__).parents[1] / "configs"

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="session")
def bags(tmp_path_factory):
    """Two 4-keyframe stack_blocks episodes (front + wrist cameras, 64 px)."""
    root = tmp_path_factory.mktemp("train_bags")
    for seed in (3, 4):
        record_expert_bag(root / f"stack_blocks_s{seed}", seed=seed, max_keyframes=4)
    return root


@pytest.fixture(scope="session")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("train_cache")


def _run(bags, cache, out, *extra):
    argv = ["--data", str(bags), "--out", str(out), "--cache-dir", str(cache), "--config", "cpu", "--batch-size", "4",
            "--threads", "1", "--log-every", "1", *map(str, extra)]
    assert T.main(argv) == 0


def _train_losses(out: Path) -> list[tuple[int, float]]:
    rows = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
    return [(r["step"], r["total"]) for r in rows if r["kind"] == "train"]


@pytest.mark.timeout(600)
def test_overfits_a_repeated_batch(bags, cache):
    config = T.TrainConfig(batch_size=2, lr=3e-2, warmup_steps=0, steps=1000, seed=1)  # LAMB steps are relative to ||w||
    ds, tasks, _, _ = T.load_data([bags], config, cache)
    trainer = T.Trainer(config, T.SampleSet(ds, tasks))
    batch = trainer.make_batch(trainer.train, np.arange(2), step=0)
    assert batch.views.shape == (2, 5, 7, 110, 110) and batch.lang.shape == (2, 77, 384)
    losses = [trainer.train_step(batch)["total"] for _ in range(20)]
    assert trainer.step == 20
    assert np.mean(losses[-3:]) < 0.6 * np.mean(losses[:3]), losses


def test_each_training_sample_gets_a_wording_of_its_command_drawn_from_seed_and_step(bags, cache):
    config = T.TrainConfig(batch_size=2, steps=10)
    ds, tasks, metas, _ = T.load_data([bags], config, cache)
    families = T.wording_families(metas, config)
    trainer = T.Trainer(config, T.SampleSet(ds, tasks), families=families)
    canonical = ds[0].command
    assert families.family(canonical)[:2] == [canonical, metas[0]["descriptions"][1]]  # the scene's templates ride along
    words = [trainer.families.draw(canonical, np.random.default_rng([config.seed, step, 0, 2])) for step in range(40)]
    assert len(set(words)) > 10 and canonical in families.family(canonical)
    a = trainer.make_batch(trainer.train, [0, 0], step=3)
    b = trainer.make_batch(trainer.train, [0, 0], step=3)
    assert torch.equal(a.lang, b.lang)  # a function of (seed, step, position): resumable
    assert not torch.equal(a.lang[0], trainer.make_batch(trainer.train, [0, 0], step=5).lang[0]) or words[3] == words[5]
    held = trainer.make_batch(trainer.train, [0], augmentation=False)  # evaluation: the bags' own words
    assert torch.equal(held.lang[0], trainer.text_encoder.encode(canonical).tokens)
    canonical_only = T.Trainer(T.TrainConfig(batch_size=2, steps=10, wordings={"mode": "canonical"}), T.SampleSet(ds, tasks),
                               families=T.wording_families(metas, T.TrainConfig(wordings={"mode": "canonical"})))
    assert torch.equal(canonical_only.make_batch(canonical_only.train, [0], step=3).lang[0], held.lang[0])


@pytest.mark.timeout(600)
def test_train_writes_checkpoints_an_agent_acts_with(bags, cache, tmp_path):
    from rvt_ros.data.dataset import BagDataset, DatasetConfig
    from rvt_ros.policy.agent import Agent

    out = tmp_path / "run"
    argv = ["--data", str(bags / "stack_blocks_s3"), "--heldout", str(bags / "stack_blocks_s4"), "--out", str(out),
            "--cache-dir", str(cache), "--config", "cpu", "--batch-size", "4", "--threads", "1", "--log-every", "1",
            "--steps", "4", "--eval-every", "2", "--checkpoint-every", "2"]
    assert T.main(argv) == 0
    assert [s for s, _ in _train_losses(out)] == [1, 2, 3, 4]
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["step_0000002", "step_0000004"]
    assert (out / "loss_curve.png").stat().st_size > 1000
    assert any((out / "tensorboard").iterdir())
    evals = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines() if '"eval"' in line]
    assert {(r["split"], r["step"]) for r in evals} == {("heldout", 2), ("train", 2), ("heldout", 4), ("train", 4)}
    for r in evals:
        assert r["samples"] == 4 and r["translation_error_mm"] >= 0 and 0 <= r["gripper_accuracy"] <= 1
        assert 0 <= r["rotation_error_deg"] <= 180 and 0 <= r["collision_accuracy"] <= 1
    config = json.loads((out / "checkpoint" / "config.json").read_text())
    meta = config["training"]
    assert meta["step"] == 4 and meta["samples_seen"] == 16 and meta["batch_size"] == 4
    assert meta["config"]["precision"] == "auto" and meta["precision"] == resolve_precision("auto", "cpu")
    assert meta["data"]["tasks"] == {"stack_blocks": 4} and len(meta["data"]["heldout_bags"]) == 1
    # the trained episode's (task, seed), for evaluation to keep its seeds disjoint; not the held-out one
    (episode,) = meta["data"]["episodes"]
    assert episode["task"] == "stack_blocks" and episode["seed"] == 3
    assert meta["data"]["heldout_bags"][0].endswith("stack_blocks_s4")
    assert meta["data"]["seed_ranges"] == {"train": {"train": 1}, "heldout": {"train": 1}}  # rvt_ros.core.seeds
    from rvt_ros.learning.evaluate import training_seeds

    assert training_seeds(config)[0] == {("stack_blocks", episode["seed"])}
    assert meta["metrics"]["heldout"]["samples"] == 4
    assert config["cameras"] == ["front", "wrist"] and config["renderer"]["splat_radius_px"] == 1
    # what the command check compares with (rvt_ros.policy.grounding): the command, its wordings, its scene's objects
    (trained,) = config["language"]["commands"]
    assert trained["task"] == "stack_blocks" and trained["wordings"][0] == trained["command"] and len(trained["wordings"]) == 12
    assert {"block", "platform"} <= set(config["language"]["scenes"]["stack_blocks"]["kinds"])
    assert config["language"]["wordings"]["mode"] == "generated"

    agent = Agent.from_checkpoint(out / "checkpoint")
    sample = BagDataset([bags], DatasetConfig(cameras=("front", "wrist")), cache_dir=cache)[0]
    action = agent.act(sample.points, sample.colors, sample.command, sample.proprio)
    assert action.position.shape == (3,) and np.all(np.isfinite(action.position))
    assert agent.renderer.workspace.contains(action.position[None], margin_m=1e-6)[0]
    # the intermediate checkpoint is a complete checkpoint too
    assert Agent.from_checkpoint(out / "checkpoints" / "step_0000002").checkpoint.metadata["step"] == 2


@pytest.mark.slow
@pytest.mark.ci
@pytest.mark.timeout(600)
def test_seed_determinism_and_resume(bags, cache, tmp_path):
    # fp32: where the CPU has native bf16, bf16 kernels round the resumed steps differently (losses off by 1e-6)
    common = ("--steps", 4, "--seed", 7, "--eval-every", 100, "--checkpoint-every", 100, "--warmup-steps", 1, "--lr", 1e-3, "--precision", "fp32")
    straight, split, other = tmp_path / "straight", tmp_path / "split", tmp_path / "other"
    _run(bags, cache, straight, *common)
    _run(bags, cache, split, *common, "--stop-at", 2)
    assert [s for s, _ in _train_losses(split)] == [1, 2]
    state = json.loads((split / "state" / "state.json").read_text())
    assert state["step"] == 2 and not (split / "checkpoints").exists()  # stop-at saves the state, not an intermediate
    # a second run into the same folder without --resume is refused
    with pytest.raises(AssertionError):
        _run(bags, cache, split, *common)
    assert T.main(["--data", str(bags), "--out", str(split), "--cache-dir", str(cache), "--resume", "--threads", "1"]) == 0
    a, b = _train_losses(straight), _train_losses(split)
    assert [s for s, _ in b] == [1, 2, 3, 4]
    assert a == b  # same seed + data: identical losses, and resuming continues exactly
    wa = json.loads((straight / "checkpoint" / "config.json").read_text())["training"]
    assert wa["step"] == 4
    from safetensors.torch import load_file

    pa, pb = load_file(str(straight / "checkpoint" / "model.safetensors")), load_file(str(split / "checkpoint" / "model.safetensors"))
    # the losses are equal to the bit; the weights to float rounding, since a CPU's BLAS may pick other
    # kernels for the resumed process's tensors (seen on an Intel Xeon: 58 of 70 tensors off by <= 3e-7)
    # but the heatmap's bias, to its own step size: its gradient is zero but for rounding (a shared
    # offset cancels in the softmax), and LAMB's trust ratio makes each step lr * |w| whatever the
    # gradient's size, so each of the two resumed steps may go either way in either run
    bias = "decoder.heatmap.bias"
    assert all(torch.allclose(pa[k], pb[k], rtol=0, atol=1e-5) for k in pa if k != bias)
    assert torch.allclose(pa[bias], pb[bias], rtol=0, atol=1e-5 + 2 * 2 * 1e-3 * pa[bias].abs().max().item())
    _run(bags, cache, other, *("--steps", 2, "--seed", 8, "--eval-every", 100, "--checkpoint-every", 100))
    assert _train_losses(other)[0][1] != a[0][1]  # another seed: other data order, augmentation and init


@pytest.mark.timeout(600)
def test_resume_may_change_the_first_decision_share_and_records_it(bags, cache, tmp_path):
    out = tmp_path / "run"
    _run(bags, cache, out, "--steps", 3, "--stop-at", 1, "--eval-every", 100, "--checkpoint-every", 100, "--warmup-steps", 1)
    resume = ["--data", str(bags), "--out", str(out), "--cache-dir", str(cache), "--resume", "--threads", "1"]
    assert T.main([*resume, "--first-decision-share", "1.5"]) == 2  # refused, state untouched
    assert json.loads((out / "state" / "state.json").read_text())["step"] == 1
    assert T.main([*resume, "--first-decision-share", "0.5"]) == 0
    training = json.loads((out / "checkpoint" / "config.json").read_text())["training"]
    assert training["step"] == 3 and training["config"]["first_decision_share"] == 0.5
    assert T.read_state(out / "state")["config"]["first_decision_share"] == 0.5  # a later --resume keeps it


@pytest.mark.timeout(600)
def test_init_from_starts_from_a_checkpoints_weights_and_refuses_another_model(bags, cache, tmp_path, capsys):
    from safetensors.torch import load_file

    first, tuned, other = tmp_path / "first", tmp_path / "tuned", tmp_path / "other"
    _run(bags, cache, first, "--steps", 2, "--eval-every", 100, "--checkpoint-every", 100)
    saved = json.loads((first / "checkpoint" / "config.json").read_text())
    assert "inference" not in saved
    (first / "checkpoint" / "config.json").write_text(json.dumps({**saved, "inference": {"test_time_shifts": 3}}))
    start = load_file(str(first / "checkpoint" / "model.safetensors"))
    config = T.TrainConfig(batch_size=2, steps=3, init_from=str(first / "checkpoint"))
    ds, tasks, _, _ = T.load_data([bags], config, cache)
    trainer = T.Trainer(config, T.SampleSet(ds, tasks))
    assert not all(torch.equal(trainer.model.state_dict()[k], start[k]) for k in start)  # the seed alone does not give them
    trainer.warm_start(config.init_from)
    model = trainer.model.state_dict()
    assert set(model) == set(start) and all(torch.equal(model[k], start[k]) for k in start)
    # a run may add the text encoder's sentence token to weights trained without it, not drop one
    with_sentence = T.Trainer(replace(config, text_encoder={"name": "minilm", "sentence_token": True}), T.SampleSet(ds, tasks))
    with_sentence.warm_start(config.init_from)
    assert all(torch.equal(with_sentence.model.state_dict()[k], start[k]) for k in start)
    sentence_ckpt = tmp_path / "sentence_checkpoint"
    shutil.copytree(first / "checkpoint", sentence_ckpt)
    sentence_config = json.loads((sentence_ckpt / "config.json").read_text())
    sentence_config["text_encoder"]["sentence_token"] = True
    (sentence_ckpt / "config.json").write_text(json.dumps(sentence_config))
    with pytest.raises(CheckpointError, match="text encoder"):
        trainer.warm_start(sentence_ckpt)

    _run(bags, cache, tuned, "--steps", 2, "--stop-at", 1, "--init-from", first / "checkpoint", "--eval-every", 100)
    assert json.loads((tuned / "checkpoint" / "config.json").read_text())["training"]["config"]["init_from"] == str(first / "checkpoint")
    # a resumed fine-tune continues its own weights and no longer needs the checkpoint it started from
    (first / "checkpoint").rename(first / "moved")
    assert T.main(["--data", str(bags), "--out", str(tuned), "--cache-dir", str(cache), "--resume", "--threads", "1"]) == 0
    assert T.read_state(tuned / "state")["step"] == 2
    # it decides as the model it started from, also after the resume
    assert json.loads((tuned / "checkpoint" / "config.json").read_text())["inference"] == {"test_time_shifts": 3}
    (first / "moved").rename(first / "checkpoint")
    # another model, a missing folder: refused before anything is written
    wider = tmp_path / "wider.yaml"
    wider.write_text("preset: cpu\nmodel: {attention_dim: 64}\n")
    argv = ["--data", str(bags), "--out", str(other), "--cache-dir", str(cache), "--threads", "1", "--batch-size", "4"]
    capsys.readouterr()
    assert T.main([*argv, "--config", str(wider), "--init-from", str(first / "checkpoint")]) == 2
    assert "model.attention_dim: checkpoint 128, this run 64" in capsys.readouterr().err
    assert T.main([*argv, "--init-from", str(tmp_path / "missing")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert not other.exists()


def test_precision_auto_is_bf16_only_where_the_device_runs_it_natively():
    from rvt_ros.policy.precision import native_bf16

    assert T.TrainConfig().precision == "auto" and T.TrainConfig.preset_config("cpu").precision == "auto"
    assert resolve_precision("auto", "cpu") == ("bf16" if native_bf16("cpu") else "fp32")
    if torch.backends.cpu.get_cpu_capability() in ("DEFAULT", "AVX2"):  # no AVX-512 at all: no AVX-512 BF16, no AMX
        assert not native_bf16("cpu") and resolve_precision("auto", "cpu") == "fp32"
    assert [resolve_precision(p, "cpu") for p in ("fp32", "bf16")] == ["fp32", "bf16"]  # asked for: kept
    with pytest.raises(ValueError, match="precision"):
        resolve_precision("fp16", "cpu")
    with pytest.raises(ValueError, match="precision"):
        T.TrainConfig(precision="fp16")


def test_kernels_held_to_avx2_run_fp32_under_auto():
    probe = ("import torch; from rvt_ros.policy.precision import native_bf16, resolve_precision; "
             "print(torch.backends.cpu.get_cpu_capability(), native_bf16('cpu'), resolve_precision('auto', 'cpu'))")
    out = subprocess.run([sys.executable, "-c", probe], env={**os.environ, **AVX2_KERNELS_ENV}, capture_output=True, text=True, timeout=120)
    assert out.stdout.split() == ["AVX2", "False", "fp32"], out.stdout + out.stderr  # even where the CPU has AVX-512 BF16


def test_resume_without_state_is_an_error(tmp_path, bags):
    assert T.main(["--data", str(bags), "--out", str(tmp_path / "nothing"), "--resume"]) == 2


def test_sampler_is_uniform_over_tasks_and_shards_the_global_batch():
    tasks = ["drawer"] * 90 + ["stack"] * 10 + ["button"] * 20
    s = T.TaskBalancedSampler(tasks, seed=0)
    idx = np.concatenate([s.batch(k, 24) for k in range(200)])
    counts = {t: np.mean([tasks[i] == t for i in idx]) for t in set(tasks)}
    for t, frac in counts.items():
        assert abs(frac - 1 / 3) < 0.03, counts
    assert len(set(idx[[tasks[i] == "stack" for i in idx]])) == 10  # every sample of a task is drawn
    np.testing.assert_array_equal(s.batch(5, 24), s.batch(5, 24))  # a function of (seed, step)
    assert not np.array_equal(s.batch(5, 24), s.batch(6, 24))
    g = s.batch(3, 8)
    np.testing.assert_array_equal(np.concatenate([s.shard(g, r, 4) for r in range(4)]), g)
    with pytest.raises(ValueError):
        s.shard(g, 0, 3)


def test_sampler_draws_the_first_decisions_at_the_configured_share():
    tasks = ["drawer"] * 60 + ["stack"] * 40
    first = [i % 10 == 0 for i in range(100)]  # every tenth sample opens an episode
    uniform = T.TaskBalancedSampler(tasks, seed=0)
    np.testing.assert_array_equal(T.TaskBalancedSampler(tasks, 0, first, 0.0).batch(7, 24), uniform.batch(7, 24))
    s = T.TaskBalancedSampler(tasks, seed=0, first=first, first_share=0.5)
    idx = np.concatenate([s.batch(k, 24) for k in range(300)])
    share = np.mean([first[i] for i in idx])
    assert abs(share - (0.5 + 0.5 * 0.1)) < 0.03, share  # the share, plus the uniform draws' own tenth
    assert abs(np.mean([tasks[i] == "drawer" for i in idx]) - 0.5) < 0.03  # still uniform over tasks
    np.testing.assert_array_equal(s.batch(5, 24), s.batch(5, 24))
    with pytest.raises(ValueError, match="first_decision_share"):
        T.TrainConfig(first_decision_share=1.0)


def test_sampler_draws_tasks_in_proportion_to_their_weights():
    tasks = ["drawer"] * 60 + ["stack"] * 40 + ["slide"] * 10
    uniform = T.TaskBalancedSampler(tasks, seed=0)
    same = T.TaskBalancedSampler(tasks, seed=0, weights={"slide": 1.0})  # weight 1 = not named: old batches
    np.testing.assert_array_equal(same.batch(7, 24), uniform.batch(7, 24))
    s = T.TaskBalancedSampler(tasks, seed=0, weights={"slide": 3.0, "stack": 0.0})
    idx = np.concatenate([s.batch(k, 24) for k in range(300)])
    share = {t: np.mean([tasks[i] == t for i in idx]) for t in set(tasks)}
    assert share.get("stack", 0) == 0 and abs(share["slide"] - 0.75) < 0.03, share
    np.testing.assert_array_equal(s.batch(5, 24), s.batch(5, 24))
    with pytest.raises(ValueError, match="no training samples.*'peg'"):
        T.TaskBalancedSampler(tasks, weights={"peg": 2.0})
    with pytest.raises(ValueError, match="no task to sample"):
        T.TaskBalancedSampler(tasks, weights={"drawer": 0, "stack": 0, "slide": 0})
    with pytest.raises(ValueError, match="task_weights"):
        T.TrainConfig(task_weights={"slide": -1})


def test_task_weights_come_from_the_command_line_and_yaml(tmp_path):
    (tmp_path / "c.yaml").write_text("preset: cpu\ntask_weights: {stack: 2}\n")
    args = T.build_parser().parse_args(["--data", "d", "--out", "o", "--config", str(tmp_path / "c.yaml"),
                                        "--task-weight", "slide=4", "--task-weight", "stack=0.5"])
    assert T.resolve_config(args).task_weights == {"stack": 0.5, "slide": 4.0}
    for bad in ("slide", "slide=x", "=2"):
        with pytest.raises(ValueError, match="TASK=WEIGHT"):
            T.parse_task_weights([bad])


def test_training_refuses_test_range_scenes(bags, cache, tmp_path, capsys):
    """A bag of a test-range seed is neither trained on nor held out (its error would tune the run)."""
    test_bag = tmp_path / "stack_blocks_s400003"
    record_expert_bag(test_bag, seed=400003, max_keyframes=2)
    for data, heldout in (([test_bag], []), ([bags / "stack_blocks_s3"], [test_bag])):
        argv = ["--data", *map(str, data), "--out", str(tmp_path / "run"), "--cache-dir", str(cache), "--steps", "1", "--threads", "1"]
        assert T.main(argv + (["--heldout", *map(str, heldout)] if heldout else [])) == 2
        err = capsys.readouterr().err
        assert "test (400000-499999) range" in err and "400003" in err
    assert not (tmp_path / "run" / "checkpoint").exists()


def test_heldout_split_keeps_whole_episodes():
    train, held = T.split_heldout(list(range(20)), 0.1, seed=0)
    assert len(held) == 2 and not set(train) & set(held) and sorted(train + held) == list(range(20))
    assert len(T.split_heldout(list(range(10)), 0.01, 0)[1]) == 1  # at least one episode, from ten on
    assert T.split_heldout([0], 0.1, 0) == ([0], [])
    assert T.split_heldout(list(range(9)), 0.5, 0) == (list(range(9)), [])  # too few episodes: all train
    assert T.split_heldout(list(range(20)), 0.0, 0) == (list(range(20)), [])


def test_few_episodes_train_on_all_and_say_so(bags, cache, tmp_path, capsys):
    _run(bags, cache, tmp_path / "run", "--steps", 1, "--eval-every", 100, "--checkpoint-every", 100)
    out = capsys.readouterr().out
    assert "warning: all 2 episodes are trained on and no held-out error will be reported" in out
    data = json.loads((tmp_path / "run" / "checkpoint" / "config.json").read_text())["training"]["data"]
    assert data["heldout_bags"] == [] and data["heldout_samples"] == 0 and data["train_samples"] == 8


def test_config_presets_yaml_and_lr_scaling(tmp_path):
    paper = T.TrainConfig.load("paper")
    assert (paper.batch_size, paper.steps, paper.warmup_steps) == (24, 100_000, 2000)
    assert paper.learning_rate == pytest.approx(2.4e-4)
    cpu = T.TrainConfig.load("cpu")
    assert cpu.learning_rate == pytest.approx(2.4e-4 * cpu.batch_size / 24)
    f = tmp_path / "run.yaml"
    f.write_text("preset: cpu\nbatch_size: 12\nmodel: {attention_dim: 64, attention_heads: 1}\naugmentation: {yaw_deg: 30}\n")
    c = T.TrainConfig.load(str(f))
    assert c.batch_size == 12 and c.learning_rate == pytest.approx(1.2e-4) and c.augmentation_config.yaw_deg == 30
    assert c.model == {"attention_dim": 64, "attention_heads": 1}
    assert T.TrainConfig.from_dict(c.to_dict()) == c
    # saved resolved: a run resumed under a later default keeps the augmentation it was trained with
    saved = c.to_dict()["augmentation"]
    assert saved == AugmentationConfig(yaw_deg=30).to_dict() and set(saved) == {f.name for f in fields(AugmentationConfig)}
    f.write_text("preset: cpu\nbatchsize: 12\n")
    with pytest.raises(ValueError, match="batchsize"):
        T.TrainConfig.load(str(f))
    with pytest.raises(ValueError):
        T.TrainConfig.load("nonexistent.yaml")


def test_shipped_wide_config_loads_and_builds_its_model():
    from rvt_ros.policy.mvt import MVT

    c = T.TrainConfig.load(str(CONFIGS / "train_cpu_wide.yaml"))
    assert (c.preset, c.steps, c.learning_rate) == ("cpu", 40000, pytest.approx(3e-3))
    model = MVT(c.model_config)  # the preset and overrides, as Trainer merges them
    assert 4.5e6 < sum(p.numel() for p in model.parameters()) < 5.0e6  # the 4.8 M its comment says


@pytest.mark.timeout(600)
def test_augmentation_coverage_counts_the_table_crops_of_each_cube(bags, cache, tmp_path):
    coverage = augmentation_coverage
    args = ["--data", str(bags), "--cache-dir", str(cache), "--repeats", "20"]
    default = coverage.main([*args, "--out", str(tmp_path / "default.json")])["tasks"]["all"]
    low_cube = tmp_path / "low_cube.yaml"  # the cube 13 cm lower: its floor below the table under every z shift
    low_cube.write_text("preset: cpu\nworkspace_center: [0.55, 0.0, 0.185]\nworkspace_size_m: 0.65\n")
    low = coverage.main([*args, "--config", str(low_cube)])["tasks"]["all"]
    assert default["samples"] == low["samples"] == 20 * 8  # 2 episodes of 4 keyframes
    assert 0.2 < default["table_cropped"] < 0.7  # P(z shift < -1 cm) = 0.46 under +-12.5 cm
    assert low["table_cropped"] == 0.0
    assert 0 < default["held"] < 1 and 0 <= default["held_flipped"] <= 1  # the grasp, then moves holding the block
    assert json.loads((tmp_path / "default.json").read_text())["tasks"]["all"] == default


def test_offline_metrics_of_a_perfect_and_a_flipped_prediction():
    from rvt_ros.core.workspace import Workspace
    from rvt_ros.perception.render import OrthoRenderer
    from rvt_ros.policy.losses import gaussian_heatmap_targets

    r = OrthoRenderer(Workspace.sim_table(), image_size=110)
    positions = np.array([[0.5, 0.05, 0.1], [0.6, -0.1, 0.2]])
    quats = euler_deg_to_quat([[180, 0, 20], [180, 10, -45]])
    uv, _ = r.project(torch.as_tensor(positions, dtype=torch.float32)[:, None, :])
    heatmaps = torch.log(gaussian_heatmap_targets(uv[:, :, 0], 110) + 1e-9)
    rotation = torch.full((2, 3, 72), -10.0)
    rotation.scatter_(2, torch.as_tensor(quat_to_bins(quats))[:, :, None], 10.0)
    out = MVTOutput(heatmaps, rotation, torch.tensor([[0.0, 1.0], [1.0, 0.0]]), torch.tensor([[1.0, 0.0], [1.0, 0.0]]))
    e = sample_errors(out, r, positions, quats, [True, False], [False, True])
    assert np.all(e["translation_error_mm"] < 2.0)  # sub-voxel decode of an exact target
    assert np.all(e["rotation_error_deg"] < 4.4)  # at most the bins' quantization
    s = summarize(e)
    assert s["gripper_accuracy"] == 1.0 and s["collision_accuracy"] == 0.5 and s["rotation_bins_accuracy"] == 1.0
    # the same grasp turned 180 degrees about the tool axis is no error
    e2 = sample_errors(out, r, positions, flip_about_tool_z(quats), [True, False], [False, True])
    np.testing.assert_allclose(e2["rotation_error_deg"], e["rotation_error_deg"], atol=1e-6)


def test_bench_train_runs_the_trainer_step_and_writes_json(tmp_path):
    from rvt_ros.benchmarks import train as bench_train

    assert bench_train.main(["--steps", "1", "--batch-size", "2", "--points", "2000", "--threads", "1", "--out", str(tmp_path)]) == 0
    report = json.loads((tmp_path / "train.json").read_text())
    row = report["rows"][0]
    assert report["benchmark"] == "train" and row["preset"] == "cpu" and row["batch"] == 2
    assert row["samples_per_s"] > 0 and row["data_ms_per_sample"] > 0 and row["model_ms_per_sample"] > 0
    # the profile: every part of the step took time, and the floor is of the order of the model's share
    assert report["parts"] == list(bench_train.PARTS) and all(row[f"{p}_ms_per_sample"] > 0 for p in bench_train.PARTS)
    # (two timings taken at different moments: on a loaded machine their ratio moves by 2x and more)
    assert 0 < row["floor_fp32_ms_per_sample"] < 5 * row["model_ms_per_sample"] and row["floor_bf16_ms_per_sample"] > 0
    assert row["matmul_gflop_per_sample"] > 0 and row["matmul_gflops"] > 0 and row["matmul_bound_ms_per_sample"] > 0
    assert (tmp_path / "train.png").stat().st_size > 10_000


@pytest.mark.timeout(600)
def test_language_probe_sees_no_shift_in_a_model_deaf_to_language(bags, cache, tmp_path):
    """rvt_ros.benchmarks.probes.language_probe: the target moves under another variation's command for a random
    model, and not at all once the language projection is zeroed (every command then looks alike)."""
    from rvt_ros.policy.agent import Agent
    from rvt_ros.policy.checkpoint import save_checkpoint

    probe = language_probe
    agent = Agent.untrained("cpu", seed=0)
    config = agent.checkpoint_config(cameras=["front", "wrist"], preset="cpu")
    args = ["--data", str(bags), "--cache-dir", str(cache), "--bags-per-task", "2"]
    hearing = probe.main(["--checkpoint", str(save_checkpoint(tmp_path / "hearing", agent.model, config)), *args])
    with torch.no_grad():
        agent.model.language.weight.zero_()
        agent.model.language.bias.zero_()
    deaf = probe.main(["--checkpoint", str(save_checkpoint(tmp_path / "deaf", agent.model, config)), *args,
                       "--out", str(tmp_path / "deaf.json")])
    for result in (hearing, deaf):
        assert result["tasks"]["stack_blocks"]["step 0"]["samples"] == 2  # one first decision per bag
        assert result["tasks"]["stack_blocks"]["later"]["samples"] == 6
        for r in result["tasks"]["stack_blocks"].values():
            assert 0 <= r["hit_share"] < 1  # untrained: not every part found
            assert sum(n for _, n in r["hits_by_variation"].values()) == r["samples"]
            assert sum(h for h, _ in r["hits_by_variation"].values()) == round(r["hit_share"] * r["samples"])
    assert max(r["shift_median_mm"] for r in hearing["tasks"]["stack_blocks"].values()) > 0
    assert all(r["shift_median_mm"] == 0 and r["gripper_flip"] == 0 for r in deaf["tasks"]["stack_blocks"].values())
    # a held-out wording has other words and length: even the deaf model's attention sees how many tokens
    assert max(r["wording_shift_median_mm"] for r in hearing["tasks"]["stack_blocks"].values()) > 0
    assert all(0 <= r["wording_hit_share"] <= 1 for r in hearing["tasks"]["stack_blocks"].values())
    for result in (hearing, deaf):  # the commands differ (another count or colour): the encoder sees it
        assert all(0 < r["token_cosine_median"] < 0.999 for r in result["tasks"]["stack_blocks"].values())
    assert json.loads((tmp_path / "deaf.json").read_text())["tasks"] == deaf["tasks"]
    for phase, pooled in hearing["all"].items():  # one task: the rows pooled over tasks are its rows
        own = hearing["tasks"]["stack_blocks"][phase]
        assert {k: own[k] for k in pooled} == pooled


@pytest.mark.timeout(600)
def test_first_decision_probe_scores_a_step_and_the_slide_run_up(bags, cache, tmp_path):
    """rvt_ros.benchmarks.probes.first_decision_probe: one decision per bag (the first, or --step's), scored
    against the bag's own label; for slide's run-up, the prediction is placed against both targets'
    run-up points."""
    from rvt_ros.learning.generate import GenerateConfig, generate
    from rvt_ros.policy.agent import Agent
    from rvt_ros.policy.checkpoint import save_checkpoint

    probe = first_decision_probe
    slide = tmp_path / "slide"
    generate(GenerateConfig(tasks=["slide_block_to_target"], episodes=1, out=str(slide), cameras=("front", "wrist"), size=64),
             log=lambda *a, **k: None, progress=False)
    agent = Agent.untrained("cpu", seed=0)
    ckpt = save_checkpoint(tmp_path / "untrained", agent.model, agent.checkpoint_config(cameras=["front", "wrist"], preset="cpu"))
    result = probe.main(["--checkpoint", str(ckpt), "--test-time-shifts", "1", "--data", str(bags), str(slide),
                         "--cache-dir", str(cache), "--out", str(tmp_path / "first.json")])
    stack, push = result["tasks"]["stack_blocks"], result["tasks"]["slide_block_to_target"]
    assert stack["samples"] == 2 and push["samples"] == 1
    # slide's first keyframe is its stop above the target: no run-up to compare with
    assert stack["nearer_asked_run_up"] is None and push["nearer_asked_run_up"] is None
    for r in (stack, push):
        assert r["position_error_median_mm"] > 0 and 0 <= r["within_share"] <= 1 and 0 <= r["yaw_error_median_deg"] <= 90
    assert json.loads((tmp_path / "first.json").read_text())["tasks"] == result["tasks"]
    # step 1, the run-up: scored against its own label and placed against both run-up points;
    # a step past the demonstration: no sample
    run_up = probe.main(["--checkpoint", str(ckpt), "--test-time-shifts", "1", "--data", str(slide), "--step", "1",
                         "--cache-dir", str(cache)])["tasks"]["slide_block_to_target"]
    assert run_up["samples"] == 1 and run_up["nearer_asked_run_up"] in (0, 1)
    assert run_up["position_error_median_mm"] != push["position_error_median_mm"]
    assert probe.main(["--checkpoint", str(ckpt), "--data", str(slide), "--step", "9", "--cache-dir", str(cache)])["tasks"] == {}


@pytest.mark.timeout(600)
def test_rotation_probe_groups_samples_by_the_demonstrated_turn(bags, cache, tmp_path):
    """rvt_ros.benchmarks.probes.rotation_probe: every sample lands in one group (the first decision, a kept yaw,
    or a turn of more than CHANGE_DEG from the keyframe before), as the bags' own labels say; yaw
    gaps are taken modulo the gripper's 180 degrees; and on a kept yaw, the prediction's distance to
    the previous keyframe's yaw is within its error plus CHANGE_DEG."""
    from rvt_ros.data.dataset import BagDataset, DatasetConfig
    from rvt_ros.policy.agent import Agent
    from rvt_ros.policy.checkpoint import save_checkpoint

    probe = rotation_probe
    assert probe.gripper_yaw_gap_deg(170.0, -5.0) == pytest.approx(5.0)
    assert probe.gripper_yaw_gap_deg(-60.0, 60.0) == pytest.approx(60.0)
    # after a recovery demonstration's perturbed keyframe (no sample) the turned-from yaw is unknown
    assert probe.group_of(2, 30.0, None) is None and probe.group_of(0, 30.0, None) == "step 0"
    assert probe.group_of(3, 30.0, 25.0) == "kept" and probe.group_of(3, 30.0, 60.0) == "changed"
    agent = Agent.untrained("cpu", seed=0)
    ckpt = save_checkpoint(tmp_path / "untrained", agent.model, agent.checkpoint_config(cameras=["front", "wrist"], preset="cpu"))
    result = probe.main(["--checkpoint", str(ckpt), "--data", str(bags), "--cache-dir", str(cache),
                         "--bags-per-task", "2", "--out", str(tmp_path / "rotation.json")])
    groups = result["tasks"]["stack_blocks"]
    ds = BagDataset(bags, DatasetConfig.for_agent(Agent.from_checkpoint(ckpt)), cache_dir=cache, log=lambda *a, **k: None)
    want = {"step 0": 0, "kept": 0, "changed": 0}
    for b in range(len(ds.bags)):
        yaws = [probe.yaw_deg(s.quaternion) for s in ds.episode_samples(b)]
        want["step 0"] += 1
        for before, after in zip(yaws, yaws[1:]):
            want["kept" if probe.gripper_yaw_gap_deg(after, before) <= probe.CHANGE_DEG else "changed"] += 1
    assert {g: r["samples"] for g, r in groups.items()} == {g: n for g, n in want.items() if n}
    assert groups["step 0"]["to_previous_median_deg"] is None
    for r in groups.values():
        assert 0 <= r["error_median_deg"] <= 90 and 0 <= r["within_share"] <= 1
    if "kept" in groups:
        assert groups["kept"]["to_previous_median_deg"] <= groups["kept"]["error_median_deg"] + probe.CHANGE_DEG
    assert json.loads((tmp_path / "rotation.json").read_text())["tasks"] == result["tasks"]


def test_held_orientations_run_from_the_grasp_to_the_sample():
    """The orientations a held move's label follows (augmentation.held_label): back to the grasp,
    within one episode, and none while the gripper is open."""
    from rvt_ros.data.dataset import Sample

    def sample(bag, step, yaw_deg, open_at_observation):
        return Sample(np.zeros((1, 3), np.float32), np.zeros((1, 3), np.float32), "turn the left tap clockwise",
                      np.array([float(open_at_observation), 0.04, 0.04, 0.0], np.float32), np.zeros(3),
                      euler_deg_to_quat([180, 0, yaw_deg]), True, False, float(step), step, bag)

    # turn_tap's expert: above, grasp, turn, let go, retreat; then the next episode
    episode = [sample("a", 0, -15, True), sample("a", 1, -15, True), sample("a", 2, -75, False),
               sample("a", 3, -75, False), sample("a", 4, -75, True), sample("b", 0, 10, False)]
    chains = [T.held_orientations(episode, i) for i in range(len(episode))]
    assert [len(c) for c in chains] == [0, 0, 1, 2, 0, 0]  # "b" is a new episode, whatever its proprio
    assert np.allclose(chains[2][0], episode[1].quaternion)
    assert np.allclose(chains[3], [episode[1].quaternion, episode[2].quaternion])


def test_loss_curves_probe_tells_a_run_inside_the_reference_band_from_one_outside(tmp_path):
    from rvt_ros.benchmarks.probes import loss_curves

    rng = np.random.default_rng(0)
    steps = np.arange(10, 510, 10)

    def write(name, offset):
        run = tmp_path / name
        run.mkdir()
        base = 20.0 * np.exp(-steps / 200.0) + 3.0
        rows = [{"kind": "train", "step": int(s), **{k: float(v + offset + rng.normal(0, 0.05)) for k in loss_curves.LOSSES}}
                for s, v in zip(steps, base)]
        rows.insert(3, {"kind": "eval", "split": "heldout", "step": 250, "total": 99.0})  # not a train row: ignored
        (run / "log.jsonl").write_text("\n".join(json.dumps(r) for r in rows))
        return run

    reference = [write(f"ref{i}", offset) for i, offset in enumerate((-0.3, 0.0, 0.3))]
    same, worse = write("same", 0.1), write("worse", 2.0)
    result = loss_curves.main(["--runs", str(same), str(worse), "--reference", *map(str, reference), "--out", str(tmp_path / "out")])
    assert result["steps"] == steps.tolist()
    assert result["inside_band"][str(same)]["total"] > 0.9 and result["inside_band"][str(worse)]["total"] == 0.0
    assert result["outside_by_band_widths"][str(same)]["total"] < 0.2 < 2.0 < result["outside_by_band_widths"][str(worse)]["total"]
    assert (tmp_path / "out" / "loss_curves.png").stat().st_size > 10_000
