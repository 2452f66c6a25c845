"""The guard's measurement (the trainer's plain photometric loss on held-out snippets), its decision, and the
exact metric rescaling it is invariant to."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from dlnet_cli.adapt.guard import decide, measure_holdout, pick_pose_network
from dlnet_cli.adapt.metric import fit_metric_scale, rescale_
from dlnet_cli.adapt.options import AdaptOptions
from dlnet_cli.adapt.replay import Replay
from dlnet_cli.adapt.run import _make_trainer
from dlnet_cli.adapt.video import ArraySequence
from dlnet_cli.inference.predictor import predict_depth
from dlnet_cli.models.weights import load_weights
from dlnet_cli.train.dataset import Snippet, SnippetDataset


def test_decision():
    assert decide(1.0, 0.9).kept and "fell" in decide(1.0, 0.9).reason
    assert not decide(1.0, 1.0).kept and "did not fall" in decide(1.0, 1.0).reason
    assert not decide(1.0, 0.96, margin=0.05).kept and decide(1.0, 0.94, margin=0.05).kept
    assert not decide(1.0, math.nan).kept
    forgot = decide(1.0, 0.9, synthetic=(0.10, 0.14), tolerance=0.25)  # photometric fell, synthetic AbsRel +40 %
    assert not forgot.kept and "forgot" in forgot.reason and forgot.to_dict()["synthetic_abs_rel_after"] == 0.14
    assert decide(1.0, 0.9, synthetic=(0.10, 0.12), tolerance=0.25).kept  # +20 %: within the tolerance
    assert not decide(1.0, 0.9, synthetic=(0.10, math.nan), tolerance=0.25).kept
    bad = decide(1.0, 0.5, failure="the loss became nan")
    assert not bad.kept and "nan" in bad.reason and bad.to_dict()["decision"] == "reverted to the starting weights"


@pytest.fixture
def tiny_setup(adapt_data, tmp_path):
    """A trainer on 6 snippets of the drive's frames (tiny random-init net) and the snippets' dataset."""
    from dlnet_cli.inference.preprocess import Preprocessor
    from dlnet_cli.io.images import list_images, read_rgb
    from dlnet_cli.io.intrinsics import load_intrinsics

    drive = adapt_data["drive"]
    pre = Preprocessor((128, 64), (64, 32), load_intrinsics(drive / "K.txt"))
    frames = {i: pre(read_rgb(f)) for i, f in enumerate(list_images(drive / "frames")[:8])}
    seq = ArraySequence("drive", frames, pre.K)
    ds = SnippetDataset([seq], [Snippet(0, t - 1, t, t + 1) for t in range(1, 7)], (64, 32), augment=False)
    model = load_weights(adapt_data["w0"])

    def make(**opts):
        return _make_trainer(model, AdaptOptions(**opts), ds, Replay(None, [], [], 0, tmp_path), tmp_path, "cpu")

    return make, ds


def test_the_guard_measures_without_the_adaptation_terms(tiny_setup):
    make, ds = tiny_setup
    plain, masked = make(outlier_mask=0.0), make(outlier_mask=1.0, depth_supervision=1.0)
    a, b = measure_holdout(plain, ds), measure_holdout(masked, ds)
    assert a.error == b.error and len(a.per_snippet) == 6 and a.norms.shape == (6, 2)
    assert masked.weights.outlier_mask == 1.0 and masked.extra_loss is None and masked.step == 0  # restored
    assert measure_holdout(plain, ds).per_snippet == a.per_snippet  # deterministic


def test_metric_rescaling_is_exact_and_invisible_to_the_guard(tiny_setup):
    make, ds = tiny_setup
    tr = make()
    before = measure_holdout(tr, ds)
    x = ds[2]["frames"][1][None]
    d0 = predict_depth(tr.depth_net.eval(), tr.model_cfg, x)
    steps = before.norms * 37.0
    s = fit_metric_scale(tr, ds, steps)
    assert s == pytest.approx(37.0, rel=1e-6)
    rescale_(tr, s)
    after = measure_holdout(tr, ds)
    assert np.allclose(after.norms, before.norms * 37.0, rtol=1e-4)
    assert after.error == pytest.approx(before.error, rel=1e-4)
    d1 = predict_depth(tr.depth_net.eval(), tr.model_cfg, x)
    assert torch.allclose(d1, d0 * 37.0, rtol=1e-5)
    assert tr.model_cfg.min_depth == pytest.approx(3.7) and tr.model_cfg.max_depth == pytest.approx(3700.0)


def test_the_guard_puts_back_a_pose_network_that_warps_worse(tiny_setup):
    """The pose network is judged apart from the depth network: one that turns the held-out snippets wildly is
    replaced by its starting state (bit for bit), one that warps better is kept."""
    make, ds = tiny_setup
    tr = make()
    good = {k: v.clone() for k, v in tr.pose_net.state_dict().items()}
    fc = tr.pose_net.decoder.out.fc
    with torch.no_grad():
        fc.bias[:] = torch.tensor([30.0, -20.0, 25.0, 50.0, 0.0, 40.0] * (fc.bias.numel() // 6))  # ~20 deg, 0.5 units
    bad = {k: v.clone() for k, v in tr.pose_net.state_dict().items()}
    worse = measure_holdout(tr, ds)
    chosen, rec = pick_pose_network(tr, ds, good, worse)
    assert rec["pose_network"] == "start" and rec["start_error"] < rec["adapted_error"] == worse.error
    assert chosen.error == rec["start_error"]
    assert all(torch.equal(v, good[k]) for k, v in tr.pose_net.state_dict().items())
    # the other way round: the adapted network warps better and stays
    better = measure_holdout(tr, ds)
    chosen, rec = pick_pose_network(tr, ds, bad, better)
    assert rec["pose_network"] == "adapted" and chosen is better
    assert all(torch.equal(v, good[k]) for k, v in tr.pose_net.state_dict().items())
