"""The RVT agent: point cloud (or rendered views) + command + proprio -> one keyframe action.

    agent = Agent.from_checkpoint("runs/cpu/checkpoint")
    action = agent.act(points, colors, "open the top drawer", proprio)   # renders, then act_views
    action = agent.act_views(views, "open the top drawer", proprio)      # views (V, 7, S, S)

The same preprocessing as training: the renderer, text encoder and proprio definition come from the
checkpoint.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch

from rvt_ros.core.limits import MAX_STEPS
from rvt_ros.core.workspace import Workspace
from rvt_ros.perception.render import OrthoRenderer
from rvt_ros.policy.checkpoint import Checkpoint, CheckpointError, load_checkpoint, make_config
from rvt_ros.policy.decode import decode_translation
from rvt_ros.policy.mvt import MVT, MVTConfig, MVTOutput
from rvt_ros.policy.precision import resolve_precision
from rvt_ros.policy.proprio import ProprioSpec
from rvt_ros.policy.rotation import bins_to_quat
from rvt_ros.policy.shift_ensemble import combine, shift_pattern, shifted_copies
from rvt_ros.policy.text import TextEncoder, make_text_encoder


@dataclass
class KeyframeAction:
    position: np.ndarray  # (3,) target tool (panda_grasptarget) position in panda_link0, metres
    quaternion: np.ndarray  # (4,) target tool orientation x, y, z, w (unit, w >= 0)
    gripper_open: bool
    ignore_collisions: bool
    confidence: float  # translation score: mean over views of the heatmap probability at the chosen voxel
    rotation_bins: np.ndarray = field(default_factory=lambda: np.zeros(3, dtype=np.int64))  # (3,) Euler bins
    gripper_open_probability: float = 0.0
    ignore_collisions_probability: float = 0.0

    def to_dict(self) -> dict:
        return {
            "position": [float(v) for v in self.position],
            "quaternion": [float(v) for v in self.quaternion],
            "gripper_open": bool(self.gripper_open),
            "ignore_collisions": bool(self.ignore_collisions),
            "confidence": float(self.confidence),
        }


def output_to_action(output: MVTOutput, renderer, index: int = 0) -> KeyframeAction:
    """One sample of an MVT output -> KeyframeAction (decode heatmaps, argmax bins and flags)."""
    decoded = decode_translation(output.heatmaps[index], renderer)
    bins = output.rotation[index].argmax(-1).cpu().numpy()
    gripper = torch.softmax(output.gripper[index].float(), -1)
    collision = torch.softmax(output.collision[index].float(), -1)
    return KeyframeAction(
        position=decoded.point.double().numpy(),
        quaternion=bins_to_quat(bins),
        gripper_open=bool(gripper[1] > gripper[0]),
        ignore_collisions=bool(collision[1] > collision[0]),
        confidence=decoded.score,
        rotation_bins=bins,
        gripper_open_probability=float(gripper[1]),
        ignore_collisions_probability=float(collision[1]),
    )


class Agent:
    """model + renderer + text encoder + proprio definition. precision: "fp32", "bf16" (autocast) or
    "auto" (bf16 where the model's device runs it natively, policy.precision); `self.precision` is
    the one it runs in. test_time_shifts: copies of the scene per decision (policy.shift_ensemble;
    1 = the views alone)."""

    def __init__(self, model: MVT, renderer, text_encoder: TextEncoder, proprio: ProprioSpec, precision: str = "fp32",
                 checkpoint: Checkpoint | None = None, test_time_shifts: int = 1):
        c = model.config
        if renderer.image_size != c.image_size or len(renderer.views) != c.num_views:
            raise CheckpointError(f"renderer {renderer} does not make the {c.num_views} views of {c.image_size} px the model expects")
        ws = renderer.workspace
        if any(abs(a - b) > 1e-9 for a, b in zip(ws.center, c.workspace_center)) or abs(ws.size - c.workspace_size_m) > 1e-9:
            raise CheckpointError(f"renderer workspace {ws} is not the model's (center {c.workspace_center}, size {c.workspace_size_m} m)")
        if text_encoder.token_dim != c.lang_dim or text_encoder.max_tokens != c.lang_len:
            raise CheckpointError(f"text encoder {text_encoder.name} makes {text_encoder.max_tokens} x {text_encoder.token_dim} tokens, the model expects {c.lang_len} x {c.lang_dim}")
        self.device = next(model.parameters()).device
        self.precision = resolve_precision(precision, self.device)  # raises ValueError on another word
        self.model = model.eval()
        self.renderer = renderer
        self.text_encoder = text_encoder
        self.proprio = proprio
        self.shift_moves = shift_pattern(test_time_shifts, c.patch_size)  # (K, 3) grid cells
        self.checkpoint = checkpoint
        self.last_output: MVTOutput | None = None  # for /rvt/heatmaps
        self.last_views: torch.Tensor | None = None
        # wall s of the last act_views' stages: the command's tokens, the shifted copies, the
        # model's forward pass, combining the copies and decoding the keyframe
        self.last_timings: dict[str, float] = {}

    @property
    def max_steps(self) -> int:
        return self.proprio.max_steps

    @classmethod
    def from_checkpoint(cls, path, precision: str | None = None, device: str = "cpu", text_encoder: TextEncoder | None = None,
                        test_time_shifts: int | None = None) -> "Agent":
        """precision and test_time_shifts: None = the checkpoint's (its config.json "inference"
        section, else fp32 and 1)."""
        ckpt = load_checkpoint(path, device=device)
        encoder = text_encoder or make_text_encoder(ckpt.text_encoder_config)
        shifts = ckpt.test_time_shifts if test_time_shifts is None else test_time_shifts
        return cls(ckpt.model, ckpt.make_renderer(), encoder, ckpt.proprio, precision or ckpt.precision, ckpt, shifts)

    @classmethod
    def load(cls, checkpoint, precision: str | None = None, test_time_shifts: int | None = None, untrained_seed: int = 0) -> "Agent":
        """A checkpoint folder -> from_checkpoint; None or "" -> a random cpu-preset agent (untrained, seeded).
        precision and test_time_shifts: None = the checkpoint's (fp32 and 1 untrained). The caller
        decides whether an untrained agent is allowed."""
        if checkpoint:
            return cls.from_checkpoint(checkpoint, precision=precision, test_time_shifts=test_time_shifts)
        return cls.untrained("cpu", precision=precision or "fp32", seed=untrained_seed, test_time_shifts=test_time_shifts)

    @classmethod
    def untrained(cls, preset: str = "cpu", renderer=None, text_encoder: TextEncoder | None = None, max_steps: int = MAX_STEPS, precision: str = "fp32",
                  seed: int = 0, test_time_shifts: int | None = None) -> "Agent":
        """A randomly initialized agent (interface tests, `allow_untrained`). The model config follows the
        renderer (image size, workspace) and the text encoder (token width). test_time_shifts: None = 1
        (no checkpoint to take it from)."""
        base = MVTConfig.preset(preset)
        renderer = renderer or OrthoRenderer(Workspace.sim_table(), image_size=base.image_size)
        encoder = text_encoder or make_text_encoder()
        ws = renderer.workspace
        config = MVTConfig.from_dict({
            **base.to_dict(), "image_size": renderer.image_size, "workspace_center": list(ws.center),
            "workspace_size_m": ws.size, "lang_dim": encoder.token_dim, "lang_len": encoder.max_tokens,
        })
        torch.manual_seed(seed)
        model = MVT(config)
        proprio = ProprioSpec(max_steps=max_steps)
        agent = cls(model, renderer, encoder, proprio, precision, test_time_shifts=test_time_shifts or 1)
        agent.checkpoint = Checkpoint(model, agent.checkpoint_config(preset=None), config, proprio)
        return agent

    def checkpoint_config(self, cameras: list = (), preset: str | None = None, training: dict | None = None) -> dict:
        """The config.json that save_checkpoint needs for this agent's model."""
        return make_config(self.model.config, self.renderer.to_config(), self.text_encoder.to_config(), self.proprio, list(cameras), preset, training)

    # ------------------------------------------------------------------ acting
    def act(self, points, colors, command: str, proprio) -> KeyframeAction:
        """points (N, 3) metres in panda_link0, colors (N, 3) in [0, 1], command text, proprio (4,)."""
        views = self.renderer.render(torch.as_tensor(points, dtype=torch.float32, device=self.device), torch.as_tensor(colors, dtype=torch.float32, device=self.device))
        return self.act_views(views, command, proprio)

    def act_views(self, views, command: str, proprio) -> KeyframeAction:
        """views (V, 7, S, S) as OrthoRenderer.render makes them, command text, proprio (4,)."""
        c = self.model.config
        views = torch.as_tensor(views, dtype=torch.float32, device=self.device)
        if views.shape != (c.num_views, c.in_channels, c.image_size, c.image_size):
            raise ValueError(f"views must be ({c.num_views}, {c.in_channels}, {c.image_size}, {c.image_size}), got {tuple(views.shape)}")
        proprio = torch.as_tensor(np.asarray(proprio, dtype=np.float32), device=self.device)
        if proprio.shape != (c.proprio_dim,) or not bool(torch.isfinite(proprio).all()):
            raise ValueError(f"proprio must be {c.proprio_dim} finite values ({', '.join(self.proprio.fields)}), got {proprio.tolist()}")
        t0 = time.perf_counter()
        language = self.text_encoder.encode(command)  # raises TextEncoderError on a bad command
        t1 = time.perf_counter()
        K = len(self.shift_moves)
        copies = shifted_copies(views, self.shift_moves, self.renderer)  # (K, V, 7, S, S)
        t2 = time.perf_counter()
        with torch.no_grad():
            output = self.model(
                copies, proprio[None].expand(K, -1), language.tokens[None].to(self.device).expand(K, -1, -1),
                language.mask[None].to(self.device).expand(K, -1), precision=self.precision,
            )
        t3 = time.perf_counter()
        if K > 1:
            output = combine(output, self.shift_moves, self.renderer)
        self.last_output, self.last_views = output, views
        action = output_to_action(output, self.renderer)
        self.last_timings = {"text_s": t1 - t0, "copies_s": t2 - t1, "model_s": t3 - t2, "decode_s": time.perf_counter() - t3}
        return action
