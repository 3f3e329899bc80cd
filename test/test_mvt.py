"""MVT: shapes, the paper preset's size, gradients, exact fast upsampling, fp32 vs bf16, configs."""
import pytest
import torch
import torch.nn.functional as F

from rvt_ros.policy.losses import gaussian_heatmap_targets, rvt_losses
from rvt_ros.policy.mvt import MVT, MVTConfig, UpsampleConv, bilinear_upsampling_matrix

OFFICIAL_PARAMETERS = 36.3e6


def tiny(decoder="conv", **kw):
    return MVTConfig(
        image_size=22, patch_size=11, lang_len=6, lang_dim=16, image_channels=8, proprio_channels=8,
        attention_dim=32, attention_heads=2, attention_head_dim=16, view_layers=1, joint_layers=1,
        decoder=decoder, decoder_channels=8, decoder_kernel=5, head_hidden=(16,), **kw,
    )


def inputs(c: MVTConfig, B=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    views = torch.rand(B, c.num_views, 7, c.image_size, c.image_size, generator=g)
    views[:, :, 3] = views[:, :, 3] * c.workspace_size_m
    views[:, :, 3, :2] = -1.0  # some background pixels
    views[:, :, 4:7] = views[:, :, 4:7] * 0.6 + 0.1
    return views, torch.rand(B, c.proprio_dim, generator=g), torch.randn(B, c.lang_len, c.lang_dim, generator=g)


@pytest.mark.parametrize("decoder", ["conv", "light"])
def test_output_shapes(decoder):
    c = tiny(decoder)
    out = MVT(c)(*inputs(c, B=3))
    assert out.heatmaps.shape == (3, 5, 22, 22)
    assert out.rotation.shape == (3, 3, 72)
    assert out.gripper.shape == (3, 2) and out.collision.shape == (3, 2)
    assert all(t.dtype == torch.float32 for t in (out.heatmaps, out.rotation, out.gripper, out.collision))


def test_cpu_preset_shapes():
    c = MVTConfig.cpu()
    assert (c.image_size, c.decoder, c.tokens_per_side) == (110, "light", 10)
    m = MVT(c).eval()
    with torch.no_grad():
        out = m(*inputs(c, B=1), precision="bf16")
    assert out.heatmaps.shape == (1, 5, 110, 110) and out.rotation.shape == (1, 3, 72)


def test_paper_preset_matches_official_size():
    c = MVTConfig.paper()
    assert (c.image_size, c.patch_size, c.tokens_per_side, c.image_channels) == (220, 11, 20, 64)
    assert (c.view_layers, c.joint_layers, c.lang_len, c.num_views, c.proprio_dim) == (4, 4, 77, 5, 4)
    assert (c.dropout, c.feedforward_mult, c.decoder) == (0.1, 4, "conv")
    n = MVT(c).num_parameters()
    assert abs(n - OFFICIAL_PARAMETERS) / OFFICIAL_PARAMETERS < 0.03, n


@pytest.mark.parametrize("decoder", ["conv", "light"])
def test_gradients_reach_every_parameter(decoder):
    c = tiny(decoder)
    m = MVT(c)
    views, proprio, lang = inputs(c)
    out = m(views, proprio, lang)
    targets = {
        "heatmaps": gaussian_heatmap_targets(torch.full((2, 5, 2), 7.0), c.image_size),
        "rotation_bins": torch.tensor([[1, 2, 3], [4, 5, 6]]),
        "gripper_open": torch.tensor([0, 1]),
        "ignore_collisions": torch.tensor([1, 0]),
    }
    rvt_losses(out, targets)["total"].backward()
    missing = [n for n, p in m.named_parameters() if p.grad is None or not torch.any(p.grad != 0)]
    assert not missing


def test_bilinear_matrix_equals_interpolate():
    x = torch.randn(3, 7, dtype=torch.float64)
    up = F.interpolate(x[None], scale_factor=5, mode="linear", align_corners=False)[0]
    torch.testing.assert_close(x @ bilinear_upsampling_matrix(7, 5).t(), up)


@pytest.mark.parametrize("kernel,size,factor", [(11, 4, 11), (3, 5, 4), (5, 3, 2)])
def test_upsample_conv_equals_interpolate_then_conv(kernel, size, factor):
    torch.manual_seed(0)
    layer = UpsampleConv(6, 5, kernel, size, factor)
    x = torch.randn(2, 6, size, size)
    torch.testing.assert_close(layer(x), layer.reference(x), atol=1e-4, rtol=1e-4)
    # gradients agree too
    x1, x2 = x.clone().requires_grad_(), x.clone().requires_grad_()
    layer(x1).square().sum().backward()
    g_fast = layer.conv.weight.grad.clone()
    layer.conv.weight.grad = None
    layer.reference(x2).square().sum().backward()
    torch.testing.assert_close(g_fast, layer.conv.weight.grad, atol=1e-3, rtol=1e-3)
    torch.testing.assert_close(x1.grad, x2.grad, atol=1e-3, rtol=1e-3)


def test_fp32_and_bf16_agree_on_argmax_of_a_fitted_model():
    """After fitting one batch the outputs are decisive, and bf16 autocast must pick the same pixels/bins."""
    torch.manual_seed(0)
    c = tiny("conv", dropout=0.0)
    m = MVT(c)
    views, proprio, lang = inputs(c, B=2)
    targets = {
        "heatmaps": gaussian_heatmap_targets(torch.tensor([[[5.0, 6.0]] * 5, [[15.0, 12.0]] * 5]), c.image_size),
        "rotation_bins": torch.tensor([[10, 36, 60], [0, 40, 71]]),
        "gripper_open": torch.tensor([1, 0]),
        "ignore_collisions": torch.tensor([0, 1]),
    }
    opt = torch.optim.Adam(m.parameters(), lr=3e-3)
    first = None
    for _ in range(60):
        loss = rvt_losses(m(views, proprio, lang), targets)["total"]
        first = first if first is not None else float(loss.detach())
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert float(loss.detach()) < 0.5 * first  # it learns
    m.eval()
    with torch.no_grad():
        a = m(views, proprio, lang, precision="fp32")
        b = m(views, proprio, lang, precision="bf16")
    # The heatmap peak spans a few pixels (sigma 1.5), whose logits can tie within bf16's 8-bit mantissa,
    # so bf16's pick must score, in fp32, within that rounding of fp32's maximum.
    fp32, picked = a.heatmaps.flatten(2), b.heatmaps.flatten(2).argmax(-1, keepdim=True)
    best = fp32.max(-1, keepdim=True).values
    assert torch.all(fp32.gather(-1, picked) >= best - 2 ** -7 * best.abs()), (fp32.argmax(-1), picked[..., 0])
    assert torch.equal(a.rotation.argmax(-1), b.rotation.argmax(-1))
    assert torch.equal(a.gripper.argmax(-1), b.gripper.argmax(-1))
    assert torch.equal(a.collision.argmax(-1), b.collision.argmax(-1))
    assert torch.equal(a.rotation.argmax(-1), targets["rotation_bins"])


def test_padded_language_tokens_are_ignored_with_a_mask():
    c = tiny("light")
    m = MVT(c).eval()
    views, proprio, lang = inputs(c, B=1)
    mask = torch.tensor([[True, True, False, False, False, False]])
    other = lang.clone()
    other[:, 2:] = torch.randn(1, 4, c.lang_dim) * 10
    with torch.no_grad():
        a, b = m(views, proprio, lang, mask), m(views, proprio, other, mask)
        unmasked = m(views, proprio, other)
    torch.testing.assert_close(a.heatmaps, b.heatmaps, atol=1e-5, rtol=1e-5)
    assert not torch.allclose(a.heatmaps, unmasked.heatmaps, atol=1e-5)


def test_language_padding_left_out_gives_the_same_outputs():
    """The forward pass drops the padding past the batch's last real token. A sample with 2 real tokens
    alone runs on 2 language tokens; beside one with 6, on all 6 with 4 masked: the same outputs."""
    c = tiny("light")
    m = MVT(c).eval()
    views, proprio, lang = inputs(c, B=2)
    mask = torch.tensor([[True, True, False, False, False, False], [True] * 6])
    with torch.no_grad():
        alone = m(views[:1], proprio[:1], lang[:1], mask[:1])
        beside = m(views, proprio, lang, mask)
    for name in ("heatmaps", "rotation", "gripper", "collision", "features"):
        torch.testing.assert_close(getattr(alone, name)[0], getattr(beside, name)[0], atol=1e-5, rtol=1e-5, msg=name)


def test_bad_inputs_are_clear_errors():
    c = tiny()
    m = MVT(c)
    views, proprio, lang = inputs(c)
    with pytest.raises(ValueError, match="views"):
        m(views[:, :4], proprio, lang)
    with pytest.raises(ValueError, match="proprio"):
        m(views, proprio[:, :3], lang)
    with pytest.raises(ValueError, match="lang"):
        m(views, proprio, lang[:, :, :8])
    with pytest.raises(ValueError, match="precision"):
        m(views, proprio, lang, precision="fp16")


def test_config_yaml_round_trip(tmp_path):
    for c in (MVTConfig.paper(), MVTConfig.cpu(), tiny("light")):
        assert MVTConfig.from_yaml(c.save_yaml(tmp_path / "c.yaml")) == c
    (tmp_path / "o.yaml").write_text("preset: cpu\nview_layers: 3\n")
    c = MVTConfig.from_yaml(tmp_path / "o.yaml")
    assert c.view_layers == 3 and c.image_size == 110
    with pytest.raises(ValueError, match="unknown"):
        MVTConfig.from_dict({"image_size": 110, "bogus": 1})
    with pytest.raises(ValueError, match="decoder"):
        MVTConfig(decoder="v2")
    with pytest.raises(ValueError, match="preset"):
        MVTConfig.preset("huge")


@pytest.mark.parametrize("decoder", ["conv", "light"])
def test_official_style_computation_gives_the_same_outputs_and_gradients(decoder):
    """rvt_ros.benchmarks.model times the official-style computation (einsum attention, convolutions at
    full resolution) of the same weights; it must compute the same function as ours, with the same
    gradients (training runs our computation)."""
    from rvt_ros.benchmarks.model import use_reference_computation

    c = tiny(decoder, dropout=0.0)  # train mode for the gradients, without random masks
    m = MVT(c)
    x = inputs(c, B=2)
    mask = torch.tensor([[True] * 3 + [False] * 3, [True] * 6])

    def run():
        m.zero_grad()
        out = m(*x, mask)
        (out.heatmaps.logsumexp((2, 3)).sum() + out.rotation.square().sum() + out.features.sum()).backward()
        return out, {n: p.grad.clone() for n, p in m.named_parameters()}

    ours, ours_grads = run()
    use_reference_computation(m)
    official, official_grads = run()
    for a, b in zip((ours.heatmaps, ours.rotation, ours.gripper, ours.features), (official.heatmaps, official.rotation, official.gripper, official.features)):
        torch.testing.assert_close(a, b, atol=1e-4, rtol=1e-4)
    for name, grad in ours_grads.items():
        torch.testing.assert_close(grad, official_grads[name], atol=1e-3, rtol=1e-3, msg=lambda m, n=name: f"{n}: {m}")


def test_language_positions_no_sample_fills_are_left_out():
    """A real token after padding (the text encoder's sentence token, in the last position) keeps its
    own position embedding; the padding before it is left out as after the last real token."""
    c = tiny("light")
    m = MVT(c).eval()
    m.language_position.data.normal_(0.0, 1.0)  # positions that matter (their 0.02 initial scale hardly does)
    views, proprio, lang = inputs(c, B=1)
    mask = torch.tensor([[True, True, False, False, False, True]])
    with torch.no_grad():
        full = m(views, proprio, lang, mask)
        other = lang.clone()
        other[:, 2:5] = torch.randn(1, 3, c.lang_dim) * 10  # the padding's values do not matter
        torch.testing.assert_close(m(views, proprio, other, mask).heatmaps, full.heatmaps, atol=1e-5, rtol=1e-5)
        # the last token counts, at its own position: moving it next to the words changes the outputs
        moved = lang.clone()
        moved[:, 2] = lang[:, 5]
        assert not torch.allclose(m(views, proprio, moved, torch.tensor([[True, True, True, False, False, False]])).heatmaps,
                                  full.heatmaps, atol=1e-4)
