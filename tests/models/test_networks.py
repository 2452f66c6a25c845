"""Networks: sizes, MACs, shapes, fused soft split == reference, Linformer equivalence, gradients, determinism."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from dlnet_cli.config import ModelConfig
from dlnet_cli.errors import DlnetError
from dlnet_cli.models.attention import Linformer
from dlnet_cli.models.blocks import set_fused
from dlnet_cli.models.build import build_depth_net, build_pose_net, disp_to_depth
from dlnet_cli.models.complexity import count_macs, count_params, fp32_mb
from dlnet_cli.models.resnet import ResNet18, load_pretrained_resnet
from dlnet_cli.models.ssmlp import SSMLP

SMALL = dict(height=64, width=96)


def _cfg(**kw) -> ModelConfig:
    return ModelConfig(**kw)


# -- sizes -------------------------------------------------------------------------------------------------------
def test_ll_parameter_counts():
    cfg = _cfg()
    depth = build_depth_net(cfg)
    assert count_params(depth) == 6_266_728
    assert round(fp32_mb(depth), 2) == 25.07
    assert count_params(depth.encoder) == 2_382_822
    assert count_params(depth.decoder) == 3_883_906
    assert count_params(build_pose_net(cfg)) == 4_330_686
    assert count_params(build_pose_net(dataclasses.replace(cfg, pose_input="pairwise"))) == 4_319_442
    lin0 = depth.decoder.blocks["0"].dl.linformer.layers[0][0].fn
    assert lin0.proj_k.numel() == 851_968


@pytest.mark.parametrize(
    ("kw", "mb"),
    [({"c": 0.5}, 57.26), ({"c": 2.0}, 14.36), ({"linformer_depth": 2}, 29.87), ({"blocks_per_stage": 2}, 33.87)],
)
def test_ablation_sizes(kw, mb):
    assert round(fp32_mb(build_depth_net(_cfg(**kw))), 2) == mb


def test_cc_parameter_counts():
    cc = build_depth_net(_cfg(variant="CC", scales=(0, 1, 2, 3)))
    # torchvision's unused fc (512*1000 + 1000) is not part of the model; with it: Monodepth2's 14,842,236 = 59.37 MB
    assert count_params(cc) + 513_000 == 14_842_236
    assert round((count_params(cc) + 513_000) * 4 / 1e6, 2) == 59.37
    assert round(count_params(build_depth_net(_cfg(variant="CC"))) / 1e6, 2) == 14.33
    assert count_params(cc.encoder) == 11_176_512


def test_macs_thop_style():
    x = torch.rand(1, 3, 128, 416)
    ll = count_macs(build_depth_net(_cfg()), x)
    cc = count_macs(build_depth_net(_cfg(variant="CC", scales=(0, 1, 2, 3))), x)
    assert abs(ll / 1.277e9 - 1) < 0.02
    assert abs(cc / 3.48e9 - 1) < 0.02


# -- shapes, range, input checks ---------------------------------------------------------------------------------
@pytest.mark.parametrize("variant", ["LL", "CL", "CC"])
def test_output_shapes_and_range(variant):
    torch.manual_seed(0)
    cfg = _cfg(variant=variant, **SMALL)
    depth, pose = build_depth_net(cfg).eval(), build_pose_net(cfg).eval()
    pair = build_pose_net(dataclasses.replace(cfg, pose_input="pairwise")).eval()
    x = torch.rand(2, 3, 64, 96)
    with torch.no_grad():
        out = depth(x)
        assert sorted(out) == [0, 3]
        for s, d in out.items():
            assert d.shape == (2, 1, 64 // 2**s, 96 // 2**s)
            assert float(d.min()) > 0 and float(d.max()) < 1
        assert pose(torch.rand(2, 9, 64, 96)).shape == (2, 2, 6)
        assert pair(torch.rand(2, 6, 64, 96)).shape == (2, 1, 6)


def test_four_scales_and_single_scale():
    x = torch.rand(1, 3, 64, 96)
    with torch.no_grad():
        assert sorted(build_depth_net(_cfg(scales=(0, 1, 2, 3), **SMALL)).eval()(x)) == [0, 1, 2, 3]
        assert sorted(build_depth_net(_cfg(scales=(0,), **SMALL)).eval()(x)) == [0]


def test_wrong_input_size_is_a_user_error():
    depth = build_depth_net(_cfg(**SMALL))
    with pytest.raises(DlnetError, match="64, 96"):
        depth(torch.rand(1, 3, 64, 128))
    with pytest.raises(DlnetError):
        build_pose_net(_cfg(**SMALL))(torch.rand(1, 6, 64, 96))


@pytest.mark.parametrize("kw", [{"height": 100}, {"variant": "XX"}, {"scales": (5,)}, {"activation": "tanh"},
                                {"c": 2.0, "heads": 16}])
def test_bad_configs(kw):
    with pytest.raises(DlnetError):
        build_depth_net(_cfg(**kw))


def test_disp_to_depth():
    disp = torch.tensor([0.0, 1.0, 0.5])
    scaled, depth = disp_to_depth(disp, 0.1, 100.0)
    assert torch.allclose(depth[:2], torch.tensor([100.0, 0.1]))
    assert torch.allclose(scaled * depth, torch.ones(3))


# -- fused soft split --------------------------------------------------------------------------------------------
def _perturb_norms(module: torch.nn.Module) -> None:
    g = torch.Generator().manual_seed(1)
    for m in module.modules():
        if isinstance(m, SSMLP):
            with torch.no_grad():
                m.norm.weight.copy_(1 + 0.3 * torch.randn(m.norm.weight.shape, generator=g))
                m.norm.bias.copy_(0.3 * torch.randn(m.norm.bias.shape, generator=g))
                m.fc.bias.copy_(0.1 * torch.randn(m.fc.bias.shape, generator=g))


def test_fused_equals_reference_for_every_ssmlp_in_the_model():
    torch.manual_seed(0)
    cfg = _cfg()
    nets = [(build_depth_net(cfg).eval(), torch.rand(1, 3, 128, 416)),
            (build_pose_net(cfg).eval(), torch.rand(1, 9, 128, 416))]
    shapes = set()
    for net, x in nets:
        _perturb_norms(net)
        inputs: dict[SSMLP, torch.Tensor] = {}
        hooks = [m.register_forward_pre_hook(lambda m, a, inputs=inputs: inputs.__setitem__(m, a[0]))
                 for m in net.modules() if isinstance(m, SSMLP)]
        with torch.no_grad():
            out_f = net(x)
            set_fused(net, False)
            out_r = net(x)
            set_fused(net, True)
        for h in hooks:
            h.remove()
        if isinstance(out_f, dict):
            for s in out_f:
                assert (out_f[s] - out_r[s]).abs().max() < 1e-4
        else:
            assert (out_f - out_r).abs().max() < 1e-5
        for m, inp in inputs.items():
            shapes.add((m.kernel, m.stride, m.padding, m.d_in, m.d_out, tuple(inp.shape)))
            with torch.no_grad():
                for t in (inp, 3.0 + 0.5 * torch.randn_like(inp)):  # real activations; offset inputs (precision)
                    ref, fus = m.forward_reference(t), m.forward_fused(t)
                    assert ref.shape == fus.shape
                    assert (ref - fus).abs().max() < 1e-4, m
    assert len(shapes) >= 15


@pytest.mark.parametrize(("k", "s", "p", "hw"), [(3, 1, 1, (7, 9)), (3, 2, 1, (8, 11)), (7, 2, 3, (13, 10)),
                                                 (1, 2, 0, (7, 8)), (1, 1, 0, (5, 5)), (5, 3, 0, (11, 14))])
def test_fused_equals_reference_odd_shapes_and_gradients(k, s, p, hw):
    torch.manual_seed(0)
    m = SSMLP(6, 5, k, s, p, act="gelu")
    _perturb_norms(m)
    x = torch.randn(2, *hw, 6, requires_grad=True)
    ref = m.forward_reference(x)
    grads_r = torch.autograd.grad(ref.square().sum(), [x, *m.parameters()])
    fus = m.forward_fused(x)
    grads_f = torch.autograd.grad(fus.square().sum(), [x, *m.parameters()])
    assert (ref - fus).abs().max() < 1e-5
    for a, b in zip(grads_r, grads_f, strict=True):
        assert torch.allclose(a, b, atol=1e-4, rtol=1e-4)


def test_fused_constant_and_padded_inputs():
    m = SSMLP(4, 8, 3, 2, 1)
    _perturb_norms(m)
    x = torch.full((1, 9, 9, 4), 2.0)
    x[:, :4] = 0.0
    with torch.no_grad():
        assert (m.forward_reference(x) - m.forward_fused(x)).abs().max() < 1e-4


# -- Linformer equivalence -----------------------------------------------------------------------------------------
@pytest.mark.parametrize(("one_kv_head", "share_kv"), [(True, True), (False, False), (True, False), (False, True)])
def test_linformer_equivalent_to_package(one_kv_head, share_kv):
    linformer = pytest.importorskip("linformer")
    torch.manual_seed(0)
    kw = dict(dim=32, seq_len=50, depth=2, k=16, heads=8, dim_head=4, one_kv_head=one_kv_head, share_kv=share_kv)
    ref = linformer.Linformer(**kw).eval()
    ours = Linformer(**kw).eval()
    assert count_params(ref) == count_params(ours)
    ours.load_state_dict({k.removeprefix("net."): v for k, v in ref.state_dict().items()})
    x = torch.randn(3, 50, 32)
    with torch.no_grad():
        assert torch.allclose(ref(x), ours(x), atol=1e-5)


# -- training behaviour ------------------------------------------------------------------------------------------
@pytest.mark.parametrize(("variant", "fused"), [("LL", True), ("LL", False), ("CL", True), ("CC", True)])
def test_backward_reaches_every_parameter(variant, fused):
    torch.manual_seed(0)
    cfg = _cfg(variant=variant, fused_soft_split=fused, height=64, width=64)
    depth, pose = build_depth_net(cfg).train(), build_pose_net(cfg).train()
    loss = sum(d.mean() for d in depth(torch.rand(2, 3, 64, 64)).values()) + pose(torch.rand(2, 9, 64, 64)).sum()
    loss.backward()
    for net in (depth, pose):
        for name, p in net.named_parameters():
            assert p.grad is not None, name
            assert torch.isfinite(p.grad).all(), name
            assert p.grad.abs().sum() > 0, name


def test_fixed_seed_same_output():
    outs = []
    for _ in range(2):
        torch.manual_seed(123)
        net = build_depth_net(_cfg(**SMALL)).eval()
        with torch.no_grad():
            outs.append(net(torch.rand(1, 3, 64, 96))[0])
    assert torch.equal(outs[0], outs[1])


def test_paper_initialisation():
    net = build_depth_net(_cfg(**SMALL))
    fc = net.encoder.embed.fc.weight.detach(), net.encoder.embed.fc.bias.detach()
    assert abs(float(fc[0].std()) - 0.02) < 0.002 and float(fc[1].abs().max()) == 0.0
    assert float(net.encoder.embed.norm.weight.detach().min()) == 1.0


# -- ResNet-18 ---------------------------------------------------------------------------------------------------
def test_resnet_torchvision_names_and_pretrained_loading(tmp_path):
    torch.manual_seed(0)
    src = ResNet18(3)
    sd = dict(src.state_dict())
    sd["fc.weight"], sd["fc.bias"] = torch.zeros(1000, 512), torch.zeros(1000)
    for key in ("conv1.weight", "bn1.running_mean", "layer1.0.conv1.weight", "layer2.0.downsample.0.weight",
                "layer4.1.bn2.num_batches_tracked"):
        assert key in sd
    path = tmp_path / "resnet18.pth"
    torch.save(sd, path)
    cfg = _cfg(variant="CC", **SMALL)
    depth, pose = build_depth_net(cfg), build_pose_net(cfg)
    assert load_pretrained_resnet(depth, path) == 1
    assert load_pretrained_resnet(pose, path) == 1
    assert torch.equal(depth.encoder.encoder.layer3[1].conv2.weight, src.layer3[1].conv2.weight)
    w = pose.encoder.encoder.conv1.weight
    assert w.shape == (64, 9, 7, 7)
    assert torch.allclose(w[:, 3:6], src.conv1.weight / 3)
    with pytest.raises(DlnetError):
        load_pretrained_resnet(build_depth_net(_cfg(**SMALL)), path)
    bad = tmp_path / "bad.pth"
    torch.save({"conv1.weight": torch.zeros(3)}, bad)
    with pytest.raises(DlnetError):
        load_pretrained_resnet(depth, bad)


def test_fused_upsample_concat_light_ssmlp():
    torch.manual_seed(0)
    from dlnet_cli.models.ssmlp import upsample2_tokens

    m = SSMLP(5 + 7, 6, 1, 1, 0, act="gelu")
    _perturb_norms(m)
    y, skip = torch.randn(2, 3, 4, 5) + 1.0, torch.randn(2, 6, 8, 7)
    with torch.no_grad():
        ref = m.forward_reference(torch.cat((upsample2_tokens(y), skip), dim=-1))
        assert (m.forward_upcat(y, skip) - ref).abs().max() < 1e-5


@pytest.mark.parametrize("act", ["sigmoid", "gelu"])
def test_fused_polyphase_head_on_upsampled_input(act):
    torch.manual_seed(0)
    from dlnet_cli.models.ssmlp import upsample2_tokens

    m = SSMLP(6, 3, 3, 1, 1, act=act)
    _perturb_norms(m)
    z = torch.randn(2, 5, 7, 6) + 0.5
    with torch.no_grad():
        ref = m.forward_reference(upsample2_tokens(z))
        assert (m.forward_up(z) - ref).abs().max() < 1e-5


def test_built_and_run_under_inference_mode():
    with torch.inference_mode():
        net = build_depth_net(_cfg(**SMALL)).eval()
        out = net(torch.rand(1, 3, 64, 96))
    assert out[0].shape == (1, 1, 64, 96)


def test_fused_ssmlp_traces_whole_under_torch_compile():
    """The weight fold is traced (not cached) under torch.compile: one graph, same output as eager."""
    torch.manual_seed(0)
    m = SSMLP(8, 16, 3, 2, 1).eval()
    x = torch.randn(1, 12, 20, 8)
    with torch.no_grad():
        ref = m(x)
        out = torch.compile(m, backend="eager", fullgraph=True)(x)
    assert torch.allclose(out, ref, atol=1e-6)


# -- fused soft split: exactness in float64, no float32 cancellation ----------------------------------------------
@pytest.mark.parametrize(("k", "s", "p", "hw"), [(3, 1, 1, (7, 9)), (3, 2, 1, (8, 11)), (7, 2, 3, (13, 10)),
                                                 (5, 3, 0, (11, 14)), (3, 2, 0, (9, 8)), (1, 2, 0, (7, 8))])
@pytest.mark.parametrize("stable", [True, False])
def test_fused_equals_reference_in_float64(k, s, p, hw, stable):
    """All three fused forms are the reference Unfold -> LayerNorm -> Linear algebraically: stable statistics in
    float64 to 1e-10; the fast ones (which compute their statistics in float32 whatever the input) to 1e-5."""
    from dlnet_cli.models.ssmlp import upsample2_tokens

    tol = 1e-10 if stable else 1e-5
    torch.manual_seed(0)
    m = SSMLP(6, 5, k, s, p, act="gelu").double()
    _perturb_norms(m)
    x = 3.0 + torch.randn(2, *hw, 6, dtype=torch.float64)  # offset: the stats must not depend on a zero mean
    with torch.no_grad():
        assert (m.forward_fused(x) - m.forward_reference(x)).abs().max() < tol
        up = SSMLP(6, 4, 3, 1, 1, act="sigmoid").double()
        _perturb_norms(up)
        m.stable = up.stable = stable
        assert (up.forward_up(x) - up.forward_reference(upsample2_tokens(x))).abs().max() < tol
        cat = SSMLP(6 + 3, 4, 1, 1, 0).double()
        _perturb_norms(cat)
        cat.stable = stable
        skip = torch.randn(2, 2 * hw[0], 2 * hw[1], 3, dtype=torch.float64) - 1.0
        ref = cat.forward_reference(torch.cat((upsample2_tokens(x), skip), dim=-1))
        assert (cat.forward_upcat(x, skip) - ref).abs().max() < tol


def _closed_form_fused(m: SSMLP, x: torch.Tensor) -> torch.Tensor:
    """Fused statistics without centring, ``var = E[x^2] - mu^2`` from box filters of per-pixel channel sums, with
    the conv of the raw (uncentred) input: the float32 cancellation that the fused path's centring avoids."""
    import torch.nn.functional as F

    k, s, p = m.kernel, m.stride, m.padding
    wc, bf = m.folded()
    num = F.conv2d(x.permute(0, 3, 1, 2), wc, None, s, p).permute(0, 2, 3, 1)
    stats = torch.stack((x.sum(-1), x.square().sum(-1)), dim=1)
    pooled = F.avg_pool2d(stats, k, s, p, divisor_override=k * k * m.d_in)
    var = (pooled[:, 1] - pooled[:, 0].square()).clamp_min(0.0)
    return F.gelu(bf + num * torch.rsqrt(var + m.norm.eps).unsqueeze(-1))


@pytest.mark.parametrize(("c", "o", "k", "s", "p"), [(16, 8, 3, 1, 1), (64, 64, 3, 2, 1), (3, 64, 7, 2, 3)])
def test_fused_float32_flat_patches_with_a_large_mean(c, o, k, s, p):
    """Flat patches with a large mean (1 + 1e-4 noise, as saturated sky): the stable fused float32 output matches
    the float64 reference to 1e-5, where ``E[x^2] - mu^2`` cancels (rounding ~6e-8 of 1 against var ~1e-8 + eps
    1e-5): the closed form, and the fast path that eager float32 takes by default, are off by more than 1e-4."""
    torch.manual_seed(0)
    m = SSMLP(c, o, k, s, p, act="gelu").eval()
    _perturb_norms(m)
    x = 1.0 + 1e-4 * torch.randn(1, 16, 16, c)
    with torch.no_grad():
        exact = m.double().forward_reference(x.double())
        m.float()
        assert not m.stable_stats(x)  # eager float32: the fast statistics by default
        fast = (m.forward_fused(x).double() - exact).abs().max()
        m.stable = True
        fused = (m.forward_fused(x).double() - exact).abs().max()
        closed = (_closed_form_fused(m, x).double() - exact).abs().max()
    assert fused < 1e-5 and closed > 1e-4 and fast > 1e-4, (float(fused), float(closed), float(fast))


def test_fused_up_forms_float32_flat_and_bf16_autocast_stats():
    """The polyphase and upsample-concat forms on flat, large-mean inputs: float32 within 1e-5 of float64; under
    bf16 autocast the statistics stay float32: bf16 inputs, bf16 convolution of the centred values, bf16 output."""
    from dlnet_cli.models.ssmlp import upsample2_tokens

    torch.manual_seed(0)
    up, cat = SSMLP(16, 3, 3, 1, 1, act="sigmoid").eval(), SSMLP(16 + 8, 6, 1, 1, 0).eval()
    _perturb_norms(up)
    _perturb_norms(cat)
    z, skip = 1.0 + 1e-4 * torch.randn(1, 6, 7, 16), 1.0 + 1e-4 * torch.randn(1, 12, 14, 8)
    with torch.no_grad():
        ex_up = up.double().forward_reference(upsample2_tokens(z.double()))
        ex_cat = cat.double().forward_reference(torch.cat((upsample2_tokens(z), skip), -1).double())
        up.float(), cat.float()
        up.stable = cat.stable = True
        assert (up.forward_up(z).double() - ex_up).abs().max() < 1e-5
        assert (cat.forward_upcat(z, skip).double() - ex_cat).abs().max() < 1e-5
        m = SSMLP(16, 8, 3, 1, 1).eval()
        x = (1.0 + 1e-2 * torch.randn(1, 8, 8, 16)).bfloat16()  # bf16 activations (x.double() is exact)
        exact = m.double().forward_reference(x.double())
        m.float()
        with torch.autocast("cpu", dtype=torch.bfloat16):
            assert m.stable_stats(x)  # autocast (and any dtype but float32) takes the stable statistics
            bf = m.forward_fused(x)
            closed = _closed_form_fused(m, x)
    assert bf.dtype == torch.bfloat16
    rel = (bf.double() - exact).abs().max() / exact.abs().max()
    assert rel < 2e-2 and (closed.double() - exact).abs().max() / exact.abs().max() > 5 * rel, float(rel)
