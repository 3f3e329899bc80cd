"""MVT: RVT's multi-view transformer (paper section 3 and appendix figure; official RVT defaults).

Read top to bottom: config, building blocks, the model.

Data flow for one sample (paper preset: V = 5 views, S = 220 px, patch 11 -> 20 x 20 tokens per view):
    views (V, 7, S, S)  r g b depth x y z, as OrthoRenderer.render makes them
      -> normalized, + 3 pixel-location channels          (V, 10, S, S)
      -> 1x1 conv                                          (V, 64, S, S)
      -> 11x11 patch conv                                  (V, 64, 20, 20)
      -> concat proprio features, + positional embedding   (V*400, 128) tokens
      -> 4 transformer layers within each view, then 4 joint layers over all V*400 image tokens and
         the language tokens                               (V*400, 128)
      -> decoder back to full resolution                   (V, F, S, S) features, (V, S, S) heatmap logits
      -> global features [max-pool tokens, heatmap-weighted sum of features] -> MLP
         -> 3 x 72 rotation bins, 2 gripper (1 = open), 2 collision (1 = ignore collisions) logits
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from rvt_ros.policy.precision import PRECISIONS

# Channel layout of a rendered view (rvt_ros.perception.render.CHANNELS).
RGB, DEPTH, XYZ = slice(0, 3), 3, slice(4, 7)
PIXEL_LOCATION_CHANNELS = 3  # view index, row, column; each in [-1, 1]
# Images per pass of the full-resolution layers. Their intermediates (4 x 110 x 110 x 32 floats, 6 MB)
# stay under glibc's 32 MB mmap threshold, so the allocator reuses memory instead of faulting fresh
# pages in for every tensor: 2-3x faster on the 2-core machine (docs/experiments/E024).
IMAGES_PER_PASS = 4


# ----------------------------------------------------------------------------------------------
# Configuration


@dataclass
class MVTConfig:
    # inputs
    num_views: int = 5  # V
    image_size: int = 220  # S, pixels per side of every view
    in_channels: int = 7  # C, rendered channels: r, g, b, depth, x, y, z
    proprio_dim: int = 4  # P (rvt_ros.policy.proprio)
    lang_len: int = 77  # L, language tokens
    lang_dim: int = 512  # D, language token width (CLIP RN50: 512, MiniLM: 384)
    workspace_center: tuple[float, float, float] = (0.55, 0.0, 0.315)  # m, to normalize the xyz channels
    workspace_size_m: float = 0.65
    # image encoder
    image_channels: int = 64  # width of the 1x1 input conv and of the patch conv
    patch_size: int = 11  # S / patch_size tokens per side
    proprio_channels: int = 64  # proprio features concatenated to every patch token
    patch_norm_groups: int = 4  # GroupNorm groups after the patch conv
    position_init_std: float = 0.02  # initial scale of the learned positional embeddings
    # transformer
    attention_dim: int = 512
    attention_heads: int = 8
    attention_head_dim: int = 64
    feedforward_mult: int = 4  # GEGLU hidden = feedforward_mult * attention_dim
    view_layers: int = 4  # attention within each view
    joint_layers: int = 4  # attention over all views + language
    dropout: float = 0.1  # on attention probabilities
    # decoder: "conv" = the official one (11x11 conv, bilinear x patch_size upsampling, 11x11 conv,
    # skip connection to the input, 3x3 conv); "light" = one transposed conv of the tokens + skip.
    decoder: str = "conv"
    decoder_channels: int = 64  # F, per-pixel feature width
    decoder_kernel: int = 11  # kernel of the two "conv" decoder convolutions around the upsampling
    final_kernel: int = 3  # the last feature conv ("conv" decoder) and the heatmap conv
    # action head
    head_hidden: tuple[int, ...] = (192, 96)
    rotation_bins: int = 72
    leaky_relu_slope: float = 0.02

    def __post_init__(self):
        self.workspace_center = tuple(float(c) for c in self.workspace_center)
        self.head_hidden = tuple(int(h) for h in self.head_hidden)
        if self.decoder not in ("conv", "light"):
            raise ValueError(f"decoder must be 'conv' or 'light', got {self.decoder!r}")
        if self.image_size % self.patch_size:
            raise ValueError(f"image_size {self.image_size} must be a multiple of patch_size {self.patch_size}")
        if self.in_channels != 7:
            raise ValueError(f"in_channels must be 7 (r, g, b, depth, x, y, z), got {self.in_channels}")

    @property
    def tokens_per_side(self) -> int:
        return self.image_size // self.patch_size

    @property
    def token_dim(self) -> int:
        """Width of an image token before the transformer's input projection."""
        return self.image_channels + self.proprio_channels

    @property
    def action_dim(self) -> int:
        return 3 * self.rotation_bins + 2 + 2

    @classmethod
    def paper(cls) -> "MVTConfig":
        """The paper / official RVT configuration (~36.3 M parameters; for GPUs)."""
        return cls()

    @classmethod
    def cpu(cls) -> "MVTConfig":
        """Trains fast on 2 CPU cores: 1.2 M parameters, ~16-18 training samples/s in bf16 at batch 8 with
        rendering (`rvt-ros bench model`, shared 2-core machine), 110 px views (10 x 10 tokens per view,
        5.9 mm voxels in the 0.65 m sim cube), 16-channel image features, attention width 128 in 2 heads of 64 (the CPU
        flash kernel is much faster at head width 64 than 32), 2 + 2 layers, light decoder, MiniLM-sized
        language tokens. No attention dropout: with dropout, SDPA falls back from the CPU flash kernel to
        the math path and samples a full attention-sized random mask, which halves training speed."""
        return cls(
            image_size=110,
            lang_dim=384,
            image_channels=16,
            proprio_channels=16,
            attention_dim=128,
            attention_heads=2,
            attention_head_dim=64,
            view_layers=2,
            joint_layers=2,
            dropout=0.0,
            decoder="light",
            decoder_channels=16,
            head_hidden=(64, 32),
        )

    @classmethod
    def preset(cls, name: str) -> "MVTConfig":
        presets = {"paper": cls.paper, "cpu": cls.cpu}
        if name not in presets:
            raise ValueError(f"unknown MVT preset {name!r}; choose one of {sorted(presets)}")
        return presets[name]()

    def to_dict(self) -> dict:
        d = asdict(self)
        d["workspace_center"] = list(self.workspace_center)
        d["head_hidden"] = list(self.head_hidden)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "MVTConfig":
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown MVTConfig fields: {unknown}")
        return cls(**d)

    def save_yaml(self, path) -> Path:
        import yaml  # lazy: the GPU check imports the model where only torch and numpy are

        path = Path(path)
        path.write_text(yaml.safe_dump(self.to_dict(), sort_keys=False))
        return path

    @classmethod
    def from_yaml(cls, path) -> "MVTConfig":
        import yaml  # lazy: as in save_yaml

        data = yaml.safe_load(Path(path).read_text())
        if isinstance(data, dict) and "preset" in data:  # {"preset": "cpu", <overrides>}
            base = cls.preset(data.pop("preset")).to_dict()
            return cls.from_dict({**base, **data})
        return cls.from_dict(data)


@dataclass
class MVTOutput:
    heatmaps: torch.Tensor  # (B, V, S, S) translation logits per view
    rotation: torch.Tensor  # (B, 3, bins) logits of the extrinsic xyz Euler angle bins
    gripper: torch.Tensor  # (B, 2) logits, index 1 = open
    collision: torch.Tensor  # (B, 2) logits, index 1 = ignore collisions
    features: torch.Tensor | None = None  # (B, action_dim + ...) global features, for inspection


# ----------------------------------------------------------------------------------------------
# Building blocks


class ViewInputs(nn.Module):
    """Rendered views -> normalized network input with pixel-location channels.

    rgb [0, 1] -> [-1, 1]; depth [0, size] m -> [0, 1] (background stays -1); xyz -> [-1, 1] over the
    workspace cube (background 0); + view index, row and column in [-1, 1].
    (B, V, 7, S, S) -> (B, V, 10, S, S)
    """

    def __init__(self, config: MVTConfig):
        super().__init__()
        V, S = config.num_views, config.image_size
        self.register_buffer("center", torch.tensor(config.workspace_center).view(1, 1, 3, 1, 1), persistent=False)
        self.half_size = config.workspace_size_m / 2
        location = torch.empty(V, PIXEL_LOCATION_CHANNELS, S, S)
        location[:, 0] = torch.linspace(-1, 1, V).view(V, 1, 1) if V > 1 else 0.0
        location[:, 1] = torch.linspace(-1, 1, S).view(1, S, 1)
        location[:, 2] = torch.linspace(-1, 1, S).view(1, 1, S)
        self.register_buffer("pixel_location", location, persistent=False)

    def forward(self, views: torch.Tensor) -> torch.Tensor:
        depth = views[:, :, DEPTH : DEPTH + 1]  # (B, V, 1, S, S)
        hit = depth >= 0
        rgb = views[:, :, RGB] * 2 - 1
        depth = torch.where(hit, depth / (2 * self.half_size), -torch.ones_like(depth))
        xyz = torch.where(hit, (views[:, :, XYZ] - self.center) / self.half_size, torch.zeros_like(views[:, :, XYZ]))
        location = self.pixel_location.expand(views.shape[0], -1, -1, -1, -1)
        return torch.cat([rgb, depth, xyz, location], dim=2)


def to_blocks(images: torch.Tensor, patch: int) -> torch.Tensor:
    """(N, C, S, S) -> (N, t, t, p, p, C), t = S / p: the pixels of each patch, channels last."""
    N, C, S, _ = images.shape
    t = S // patch
    return images.view(N, C, t, patch, t, patch).permute(0, 2, 4, 3, 5, 1)


def from_blocks(blocks: torch.Tensor) -> torch.Tensor:
    """(N, t, t, p, p, C) -> (N, C, S, S): to_blocks undone."""
    N, t, _, p, _, C = blocks.shape
    return blocks.permute(0, 5, 1, 3, 2, 4).reshape(N, C, t * p, t * p)


def heatmap_weights(heatmaps: torch.Tensor) -> torch.Tensor:
    """(N, S, S) logits -> (N, S*S) float32 softmax, detached: the weights of the global features
    (no gradient into the heatmap through them)."""
    return torch.softmax(heatmaps.detach().float().flatten(1), dim=1)


def weighted_sum(features: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """features (N, C, P), weights (N, P) -> (N, C): sum over the P pixels of weights * features."""
    return torch.bmm(features, weights.to(features.dtype)[:, :, None])[:, :, 0]


class ConvBlock(nn.Module):
    """Conv2d (+ optional GroupNorm) + LeakyReLU."""

    def __init__(self, in_channels, out_channels, kernel, slope, stride=1, padding=None, norm_groups=0):
        super().__init__()
        padding = kernel // 2 if padding is None else padding
        self.conv = nn.Conv2d(in_channels, out_channels, kernel, stride=stride, padding=padding)
        self.norm = nn.GroupNorm(norm_groups, out_channels) if norm_groups else nn.Identity()
        self.slope = slope

    def forward(self, x):
        return F.leaky_relu(self.norm(self.conv(x)), self.slope)


def bilinear_upsampling_matrix(size_in: int, factor: int) -> torch.Tensor:
    """(size_in * factor, size_in) matrix U with U @ x = 1D bilinear upsampling of x by an integer factor,
    identical to F.interpolate(mode="bilinear", align_corners=False) along one axis."""
    size_out = size_in * factor
    source = ((torch.arange(size_out, dtype=torch.float64) + 0.5) / factor - 0.5).clamp(min=0)
    lower = source.floor().long().clamp(max=size_in - 1)
    upper = (lower + 1).clamp(max=size_in - 1)
    weight_upper = source - lower
    matrix = torch.zeros(size_out, size_in, dtype=torch.float64)
    rows = torch.arange(size_out)
    matrix.index_put_((rows, lower), 1 - weight_upper, accumulate=True)
    matrix.index_put_((rows, upper), weight_upper, accumulate=True)
    return matrix


class UpsampleConv(nn.Module):
    """Bilinear upsampling by `factor` followed by a k x k convolution ("same" zero padding) -- computed
    without ever running the convolution at full resolution.

    Both steps are linear, and bilinear upsampling is separable: with A_dy = (row shift dy) @ U_rows and
    A_dx = (column shift dx) @ U_cols, the result is
        out[o] = bias[o] + sum_{dy, dx} A_dy (sum_i W[o, i, dy, dx] x[i]) A_dx^T.
    The channel mixing runs at low resolution and the two interpolation products are plain matmuls:
    about 1/15 of the multiply-adds of conv(upsample(x)) for 64 channels, 20 -> 220 px, k = 11, and the
    same numbers up to float rounding (tested against F.interpolate + F.conv2d).
    Parameters are exactly those of nn.Conv2d(in_channels, out_channels, kernel).
    (N, in, h, w) -> (N, out, h * factor, w * factor)
    """

    def __init__(self, in_channels: int, out_channels: int, kernel: int, size_in: int, factor: int):
        super().__init__()
        self.conv = nn.Conv2d(in_channels, out_channels, kernel, padding=kernel // 2)  # holds the parameters
        self.kernel, self.size_in, self.factor = kernel, size_in, factor
        upsample = bilinear_upsampling_matrix(size_in, factor)  # (S, h)
        size_out, pad = size_in * factor, kernel // 2
        shifted = torch.zeros(kernel, size_out, size_in, dtype=torch.float64)  # A[d][r] = U[r + d - pad]
        for d in range(kernel):
            lo, hi = max(0, pad - d), min(size_out, size_out + pad - d)
            shifted[d, lo:hi] = upsample[lo + d - pad : hi + d - pad]
        # rows: (S_out, k * h) [r, (dy, p)]; columns: (k * w, S_out) [(dx, q), c]
        self.register_buffer("rows", shifted.permute(1, 0, 2).reshape(size_out, kernel * size_in).float(), persistent=False)
        self.register_buffer("columns", shifted.permute(0, 2, 1).reshape(kernel * size_in, size_out).float(), persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        N, _, h, w = x.shape
        O, k = self.conv.out_channels, self.kernel  # output is (N, O, S, S), S = h * factor
        weight = self.conv.weight  # (O, I, dy, dx)
        # channel mixing for every kernel offset, at low resolution
        mixed = torch.matmul(weight.permute(0, 2, 3, 1).reshape(O * k * k, -1), x.reshape(N, -1, h * w))  # (N, O*k*k, h*w)
        mixed = mixed.view(N, O, k, k, h, w).permute(0, 1, 2, 4, 3, 5).reshape(N, O, k * h, k * w)  # [(dy, p), (dx, q)]
        out = torch.matmul(mixed, self.columns.to(mixed.dtype))  # (N, O, k*h, S) [(dy, p), c]
        out = torch.matmul(self.rows.to(mixed.dtype), out)  # (N, O, S, S)
        return out + self.conv.bias.to(out.dtype).view(1, O, 1, 1)

    def reference(self, x: torch.Tensor) -> torch.Tensor:
        """The plain (slow) computation: F.conv2d(F.interpolate(x)); for tests and benchmarks."""
        up = F.interpolate(x, scale_factor=self.factor, mode="bilinear", align_corners=False)
        return self.conv(up)


class Attention(nn.Module):
    """Pre-norm multi-head self-attention with SDPA; dropout on the attention probabilities.
    (B, N, dim) -> (B, N, dim), to be added to the residual stream."""

    def __init__(self, dim: int, heads: int, head_dim: int, dropout: float):
        super().__init__()
        self.norm = nn.LayerNorm(dim)
        self.heads, self.head_dim, self.dropout = heads, head_dim, dropout
        self.qkv = nn.Linear(dim, 3 * heads * head_dim, bias=False)
        self.out = nn.Linear(heads * head_dim, dim)

    def forward(self, x: torch.Tensor, key_mask: torch.Tensor | None = None) -> torch.Tensor:
        B, N, _ = x.shape
        q, k, v = self.qkv(self.norm(x)).view(B, N, 3, self.heads, self.head_dim).permute(2, 0, 3, 1, 4)  # 3 x (B, H, N, hd)
        mask = None if key_mask is None else key_mask[:, None, None, :]  # (B, 1, 1, N) True = attend
        y = F.scaled_dot_product_attention(q, k, v, attn_mask=mask, dropout_p=self.dropout if self.training else 0.0)
        return self.out(y.transpose(1, 2).reshape(B, N, self.heads * self.head_dim))


class FeedForward(nn.Module):
    """Pre-norm GEGLU feed-forward: dim -> 2 * hidden -> (a * gelu(b)) -> dim."""

    def __init__(self, dim: int, mult: int):
        super().__init__()
        self.norm = nn.LayerNorm(dim)
        self.up = nn.Linear(dim, 2 * mult * dim)
        self.down = nn.Linear(mult * dim, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        value, gate = self.up(self.norm(x)).chunk(2, dim=-1)
        return self.down(value * F.gelu(gate))


class TransformerLayer(nn.Module):
    def __init__(self, config: MVTConfig):
        super().__init__()
        c = config
        self.attention = Attention(c.attention_dim, c.attention_heads, c.attention_head_dim, c.dropout)
        self.feedforward = FeedForward(c.attention_dim, c.feedforward_mult)

    def forward(self, x, key_mask=None):
        x = x + self.attention(x, key_mask)
        return x + self.feedforward(x)


class ConvDecoder(nn.Module):
    """The official decoder: tokens (N, token_dim, t, t) -> 11x11 conv -> bilinear upsampling to S ->
    11x11 conv -> concat the network input (skip) -> 3x3 conv = features (N, F, S, S) -> 3x3 conv = logits.
    Returns the heatmap logits (N, S, S) and the heatmap-weighted sum of the features (N, F)."""

    def __init__(self, config: MVTConfig, input_channels: int):
        super().__init__()
        c, t = config, config.tokens_per_side
        self.slope = c.leaky_relu_slope
        self.tokens_conv = ConvBlock(c.token_dim, c.decoder_channels, c.decoder_kernel, self.slope)
        self.upsample_conv = UpsampleConv(c.decoder_channels, c.decoder_channels, c.decoder_kernel, t, c.patch_size)
        self.features = ConvBlock(c.decoder_channels + input_channels, c.decoder_channels, c.final_kernel, self.slope)
        self.heatmap = nn.Conv2d(c.decoder_channels, 1, c.final_kernel, padding=c.final_kernel // 2)

    def forward(self, tokens, inputs, input_blocks=None):  # (N, token_dim, t, t), (N, 10, S, S); blocks: the light decoder's
        x = self.tokens_conv(tokens)  # (N, F, t, t)
        x = F.leaky_relu(self.upsample_conv(x), self.slope)  # (N, F, S, S)
        features = self.features(torch.cat([x, inputs.to(x.dtype)], dim=1))  # (N, F, S, S)
        heatmaps = self.heatmap(features)[:, 0]  # (N, S, S)
        weights = heatmap_weights(heatmaps)  # (N, S*S)
        return heatmaps, weighted_sum(features.flatten(2), weights)  # (N, S, S), (N, F)


class LightDecoder(nn.Module):
    """CPU decoder: tokens (N, token_dim, t, t) -> transposed conv (kernel = stride = patch) + LeakyReLU
    = x (N, F, S, S); features = [x, network input (skip)] (N, F + 10, S, S); heatmap logits = 3x3
    conv of the features (N, S, S); and the heatmap-weighted sum of the features (N, F + 10).

    Computed without the full-resolution tensors of that description: the transposed conv writes
    non-overlapping patches, so it is one matmul into pixel blocks (to_blocks); the 3x3 conv's channel
    mixing runs per pixel into its 9 taps, which are then summed shifted; the weighted sum takes x and
    the input apart. The same numbers up to float rounding (tested against the convolutions).
    """

    def __init__(self, config: MVTConfig, input_channels: int):
        super().__init__()
        c = config
        self.slope, self.patch = c.leaky_relu_slope, c.patch_size
        self.upsample = nn.ConvTranspose2d(c.token_dim, c.decoder_channels, c.patch_size, stride=c.patch_size)  # holds the parameters
        self.heatmap = nn.Conv2d(c.decoder_channels + input_channels, 1, c.final_kernel, padding=c.final_kernel // 2)

    def forward(self, tokens, inputs, input_blocks):
        """tokens (N, token_dim, t, t), inputs (N, 10, S, S) and the same as to_blocks (N, t, t, p, p, 10)."""
        N, _, t, _ = tokens.shape
        p, k, S = self.patch, self.heatmap.kernel_size[0], tokens.shape[-1] * self.patch
        up = self.upsample.weight  # (token_dim, F, p, p)
        Fc = up.shape[1]
        x = F.linear(tokens.permute(0, 2, 3, 1), up.permute(0, 2, 3, 1).flatten(1).t(), self.upsample.bias.repeat(p * p))
        x = F.leaky_relu_(x, self.slope).view(N, t, t, p, p, Fc)  # (N, t, t, p, p, F)
        # the 3x3 conv: each pixel's features mixed into the k*k taps, then the taps summed shifted
        taps = self.heatmap.weight[0].flatten(1)  # (F + 10, k*k)
        mixed = F.linear(input_blocks.to(x.dtype), taps[Fc:].t())  # (N, t, t, p, p, k*k)
        mixed.view(-1, k * k).addmm_(x.view(-1, Fc), taps[:Fc].to(x.dtype))
        # into a zero border of k // 2 in one copy, the blocks put back in image order on the way
        h = k // 2
        padded = mixed.new_zeros(N, k * k, S + 2 * h, S + 2 * h)
        padded[:, :, h : h + S, h : h + S].unflatten(2, (t, p)).unflatten(4, (t, p)).copy_(mixed.permute(0, 5, 1, 3, 2, 4))
        heatmaps = padded[:, 0, :S, :S] + self.heatmap.bias.to(mixed.dtype)
        for tap in range(1, k * k):
            dy, dx = divmod(tap, k)
            heatmaps += padded[:, tap, dy : dy + S, dx : dx + S]
        weights = heatmap_weights(heatmaps)  # (N, S*S)
        block_weights = to_blocks(weights.view(N, 1, S, S), p).reshape(N, 1, -1)  # (N, 1, S*S) in x's pixel order
        weighted_x = torch.bmm(block_weights.to(x.dtype), x.reshape(N, -1, Fc))[:, 0]  # (N, F): x stays channels last
        weighted_inputs = weighted_sum(inputs.flatten(2).to(x.dtype), weights)
        return heatmaps, torch.cat([weighted_x, weighted_inputs], dim=1)  # (N, S, S), (N, F + 10)

    def reference(self, tokens, inputs, input_blocks=None):
        """The plain (slow) computation with the convolutions; for tests and benchmarks."""
        x = F.leaky_relu(self.upsample(tokens), self.slope)  # (N, F, S, S)
        features = torch.cat([x, inputs.to(x.dtype)], dim=1)  # (N, F + 10, S, S)
        heatmaps = self.heatmap(features)[:, 0]
        weights = heatmap_weights(heatmaps)
        return heatmaps, weighted_sum(features.flatten(2), weights)


def decoder_feature_dim(config: MVTConfig, input_channels: int) -> int:
    return config.decoder_channels + (input_channels if config.decoder == "light" else 0)


# ----------------------------------------------------------------------------------------------
# The model


class MVT(nn.Module):
    def __init__(self, config: MVTConfig):
        super().__init__()
        c = self.config = config
        V, t = c.num_views, c.tokens_per_side
        input_channels = c.in_channels + PIXEL_LOCATION_CHANNELS
        slope = c.leaky_relu_slope
        # image encoder
        self.inputs = ViewInputs(c)
        # the two convolutions' parameters; encode_patches computes them
        self.input_conv = ConvBlock(input_channels, c.image_channels, 1, slope)
        self.patchify = ConvBlock(c.image_channels, c.image_channels, c.patch_size, slope, stride=c.patch_size, padding=0, norm_groups=c.patch_norm_groups)
        self.proprio = nn.Linear(c.proprio_dim, c.proprio_channels)
        self.language = nn.Linear(c.lang_dim, c.token_dim)
        self.image_position = nn.Parameter(torch.randn(1, V * t * t, c.token_dim) * c.position_init_std)
        self.language_position = nn.Parameter(torch.randn(1, c.lang_len, c.token_dim) * c.position_init_std)
        # transformer
        self.to_attention = nn.Linear(c.token_dim, c.attention_dim)
        self.view_layers = nn.ModuleList(TransformerLayer(c) for _ in range(c.view_layers))
        self.joint_layers = nn.ModuleList(TransformerLayer(c) for _ in range(c.joint_layers))
        self.from_attention = nn.Linear(c.attention_dim, c.token_dim)
        # decoder and action head
        self.decoder = (ConvDecoder if c.decoder == "conv" else LightDecoder)(c, input_channels)
        feature_dim = V * (c.token_dim + decoder_feature_dim(c, input_channels))
        head, width = [], feature_dim
        for hidden in c.head_hidden:
            head += [nn.Linear(width, hidden), nn.ReLU()]
            width = hidden
        head.append(nn.Linear(width, c.action_dim))
        self.head = nn.Sequential(*head)

    def encode_patches(self, input_blocks: torch.Tensor) -> torch.Tensor:
        """The 1x1 input conv and the patch conv (kernel = stride = patch) with their activations, as
        two matmuls on pixel blocks: patches do not overlap, so these are the convolutions' numbers
        without their full-resolution passes. (N, t, t, p, p, 10) -> (N, t, t, 64) tokens."""
        first, patch, slope = self.input_conv.conv, self.patchify.conv, self.config.leaky_relu_slope
        x = F.leaky_relu_(F.linear(input_blocks, first.weight.flatten(1), first.bias), slope)  # (N, t, t, p, p, 64)
        x = F.linear(x.flatten(3), patch.weight.permute(0, 2, 3, 1).flatten(1), patch.bias)  # (N, t, t, 64)
        x = self.patchify.norm(x.permute(0, 3, 1, 2))  # GroupNorm over (N, 64, t, t)
        return F.leaky_relu_(x, slope).permute(0, 2, 3, 1)

    def encode_patches_reference(self, input_blocks: torch.Tensor) -> torch.Tensor:
        """encode_patches with the two convolutions; for tests and benchmarks."""
        return self.patchify(self.input_conv(from_blocks(input_blocks))).permute(0, 2, 3, 1)

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())

    def forward(
        self,
        views: torch.Tensor,
        proprio: torch.Tensor,
        lang: torch.Tensor,
        lang_mask: torch.Tensor | None = None,
        precision: str = "fp32",
    ) -> MVTOutput:
        """views (B, V, 7, S, S) rendered views; proprio (B, P); lang (B, L, D) token embeddings;
        lang_mask (B, L) bool, True = real token (None: all real); precision "fp32" or "bf16" (autocast).
        Returns float32 MVTOutput."""
        c = self.config
        if views.dim() != 5:
            raise ValueError(f"views must be (B, {c.num_views}, {c.in_channels}, {c.image_size}, {c.image_size}), got {tuple(views.shape)}")
        B, V, C, S, _ = views.shape
        if (V, C, S) != (c.num_views, c.in_channels, c.image_size) or views.shape[-1] != S:
            raise ValueError(f"views must be (B, {c.num_views}, {c.in_channels}, {c.image_size}, {c.image_size}), got {tuple(views.shape)}")
        if proprio.shape != (B, c.proprio_dim):
            raise ValueError(f"proprio must be ({B}, {c.proprio_dim}), got {tuple(proprio.shape)}")
        if lang.shape != (B, c.lang_len, c.lang_dim):
            raise ValueError(f"lang must be ({B}, {c.lang_len}, {c.lang_dim}), got {tuple(lang.shape)}")
        if precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
        with torch.autocast(views.device.type, dtype=torch.bfloat16, enabled=precision == "bf16"):
            out = self._forward(views, proprio, lang, lang_mask)
        return MVTOutput(*(x.float() for x in out))

    def _forward(self, views, proprio, lang, lang_mask):
        c = self.config
        B, V, S, t = views.shape[0], c.num_views, c.image_size, c.tokens_per_side
        T = t * t  # tokens per view

        inputs = self.inputs(views).flatten(0, 1)  # (B*V, 10, S, S)
        input_blocks = to_blocks(inputs, c.patch_size).contiguous()  # (B*V, t, t, p, p, 10)
        x = torch.cat([self.encode_patches(b) for b in input_blocks.split(IMAGES_PER_PASS)])  # (B*V, t, t, 64)
        x = x.reshape(B, V * T, c.image_channels)  # (B, V*T, 64)
        p = F.leaky_relu(self.proprio(proprio), c.leaky_relu_slope)  # (B, 64)
        x = torch.cat([x, p[:, None, :].expand(-1, V * T, -1).to(x.dtype)], dim=-1)  # (B, V*T, 128)
        x = x + self.image_position
        positions = self.language_position
        if lang_mask is not None:
            # positions no sample fills (padding) are masked out of every attention and their outputs
            # are dropped: leaving them out gives the same numbers with fewer tokens
            used = lang_mask.bool().any(0).nonzero()[:, 0]
            lang, lang_mask, positions = lang[:, used], lang_mask[:, used], positions[:, used]
        L = lang.shape[1]
        words = F.leaky_relu(self.language(lang), c.leaky_relu_slope) + positions  # (B, L, 128)

        x = self.to_attention(x)  # (B, V*T, A)
        x = x.reshape(B * V, T, -1)  # each view attends to itself
        for layer in self.view_layers:
            x = layer(x)  # (B*V, T, A)
        x = torch.cat([self.to_attention(words).to(x.dtype), x.reshape(B, V * T, -1)], dim=1)  # (B, L + V*T, A)
        key_mask = None
        if lang_mask is not None:
            key_mask = torch.cat([lang_mask.bool(), torch.ones(B, V * T, dtype=torch.bool, device=x.device)], dim=1)
        for layer in self.joint_layers:
            x = layer(x, key_mask)
        x = self.from_attention(x[:, L:])  # (B, V*T, 128) image tokens only

        tokens = x.reshape(B * V, t, t, -1).permute(0, 3, 1, 2)  # (B*V, 128, t, t)
        passes = [self.decoder(*chunk) for chunk in zip(*(z.split(IMAGES_PER_PASS) for z in (tokens, inputs, input_blocks)))]
        heatmaps = torch.cat([h for h, _ in passes])  # (B*V, S, S)
        weighted = torch.cat([w for _, w in passes])  # (B*V, F)

        # global features: max-pooled tokens and heatmap-weighted features, per view
        pooled = tokens.amax(dim=(2, 3)).view(B, -1)  # (B, V*128)
        global_features = torch.cat([pooled.float(), weighted.float().view(B, -1)], dim=1)  # (B, V*128 + V*F)
        action = self.head(global_features.to(x.dtype)).float()  # (B, 3*bins + 4)

        bins = c.rotation_bins
        rotation = action[:, : 3 * bins].view(B, 3, bins)
        gripper = action[:, 3 * bins : 3 * bins + 2]
        collision = action[:, 3 * bins + 2 : 3 * bins + 4]
        return heatmaps.view(B, V, S, S), rotation, gripper, collision, global_features
