"""The closed-form pose head: ridge rows by hand, targets from two-view records and GPS steps, and a fit that makes a
random-init pose network reproduce the rotations and metric steps it was fitted to."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from dlnet_cli.adapt.pose_head import ALPHAS, cv_alpha, fit_pose_head, head_features, head_targets, ridge_row
from dlnet_cli.adapt.track_poses import flip_pose_record


def test_cross_validation_prefers_the_fit_that_generalises():
    rng = np.random.default_rng(1)
    f = rng.normal(size=(40, 3))
    y_lin = f @ np.array([1.0, 2.0, -1.0]) + 0.01 * rng.normal(size=40)
    assert cv_alpha(f, y_lin, np.arange(40), np.zeros(3)) == ALPHAS[0]  # a linear truth: the least pull
    noise = rng.normal(size=(40, 30))
    y_noise = rng.normal(size=40)  # nothing to learn from 30 noise features: the strongest pull home wins
    assert cv_alpha(noise, y_noise, np.arange(40), np.zeros(30)) == ALPHAS[-1]


def test_ridge_row_recovers_a_linear_map_and_stays_home_when_regularised():
    rng = np.random.default_rng(0)
    f = rng.normal(size=(50, 4))
    w_true, b_true = np.array([1.0, -2.0, 0.5, 3.0]), 0.7
    w, b = ridge_row(f, f @ w_true + b_true, np.zeros(4), 1e-9)
    assert np.allclose(w, w_true, atol=1e-6) and b == pytest.approx(b_true, abs=1e-6)
    w0 = np.array([0.1, 0.2, 0.3, 0.4])
    w, _ = ridge_row(f, f @ w_true + b_true, w0, 1e9)
    assert np.allclose(w, w0, atol=1e-6)


def _yaw_record(theta: float, direction, ok: float = 1.0) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    R = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    row = np.concatenate([[ok], R.ravel(), direction])
    return np.stack([row, row]).astype(np.float64)


def test_targets_take_the_gps_length_where_known_else_the_network_length():
    rec = _yaw_record(0.05, [0.0, 0.0, 1.0])[None]
    out = np.zeros((1, 2, 6))
    out[0, :, 5] = [0.3, 0.4]  # the network's translation lengths
    y, ok = head_targets(rec, out, np.array([[2.0, np.nan]]))
    assert ok.tolist() == [[True, True]]
    assert np.allclose(y[0, :, :3], [[0, 0.05, 0], [0, 0.05, 0]], atol=1e-6)  # the axis-angle of a yaw
    assert y[0, 0, 3:].tolist() == pytest.approx([0, 0, 2.0]) and y[0, 1, 3:].tolist() == pytest.approx([0, 0, 0.4])


def _random_snippets(adapt_data, name: str, seed: int, n: int):
    """A trainer of the tiny random-init weights on ``n`` snippets (t-1, t, t+1) of random 64x32 frames, and
    their un-augmented dataset."""
    from dlnet_cli.adapt.video import ArraySequence
    from dlnet_cli.config import TrainConfig
    from dlnet_cli.geometry.camera import Intrinsics
    from dlnet_cli.models.weights import load_weights
    from dlnet_cli.train.dataset import Snippet, SnippetDataset
    from dlnet_cli.train.trainer import Trainer

    model = load_weights(adapt_data["w0"])
    rng = np.random.default_rng(seed)
    frames = {i: (rng.random((32, 64, 3)) * 255).astype(np.uint8) for i in range(n + 2)}
    seq = ArraySequence("s", frames, Intrinsics(40.0, 40.0, 31.5, 15.5, 64, 32))
    ds = SnippetDataset([seq], [Snippet(0, t - 1, t, t + 1) for t in range(1, n + 1)], (64, 32), augment=False)
    trainer = Trainer(model.cfg, TrainConfig(batch=2), ds, adapt_data["base"] / name, workers=0)
    trainer.load_networks(model)
    return trainer, ds


def test_the_fit_makes_the_network_reproduce_the_video_geometry(adapt_data):
    """A random-init tiny network on 10 snippets of a drive, each with its own yaw and GPS step: after the fit its
    (un-augmented) outputs give those rotations and metric steps on the fitted snippets."""
    trainer, ds = _random_snippets(adapt_data, "head-run", 0, 10)
    snippets = ds.snippets
    yaws = np.linspace(-0.04, 0.04, len(snippets))
    records = {i: _yaw_record(float(y), [0.0, 0.0, 1.0]) for i, y in enumerate(yaws)}
    steps = np.linspace(0.5, 2.0, len(snippets))[:, None].repeat(2, 1)
    rec = fit_pose_head(trainer, ds, records, steps, alphas=(1e-6,))  # random frames: nothing to cross-validate
    assert rec["fitted"] and rec["samples"] == 20 and rec["sides"] == 40
    assert rec["rotation_error_deg_after"]["mean"] < 0.25 * rec["rotation_error_deg_before"]["mean"]
    head = trainer.pose_net.decoder.out.fc
    trainable = [p for p in trainer.pose_net.parameters() if p.requires_grad]
    assert len(trainable) == 2 and trainable[0] is head.weight and trainable[1] is head.bias  # the encoder frozen
    _, out = head_features(trainer, ds, flip=False)
    assert np.abs(out[:, :, 1] - yaws[:, None]).max() < 0.01  # radians of yaw
    assert np.abs(np.linalg.norm(out[:, :, 3:], axis=-1) - steps).max() < 0.2  # meters
    _, out_f = head_features(trainer, ds, flip=True)  # the mirrored frames turn the other way
    want = np.stack([flip_pose_record(records[i]) for i in range(len(snippets))])
    assert np.corrcoef(out_f[:, 0, 1], want[:, 0, 3])[0, 1] > 0.9  # sin(yaw) term of the mirrored rotation


def test_without_two_view_poses_nothing_is_fitted(adapt_data):
    from dlnet_cli.adapt.video import ArraySequence
    from dlnet_cli.config import TrainConfig
    from dlnet_cli.geometry.camera import Intrinsics
    from dlnet_cli.models.weights import load_weights
    from dlnet_cli.train.dataset import Snippet, SnippetDataset
    from dlnet_cli.train.trainer import Trainer

    model = load_weights(adapt_data["w0"])
    frames = {i: np.full((32, 64, 3), 100, np.uint8) for i in range(5)}
    seq = ArraySequence("s", frames, Intrinsics(40.0, 40.0, 31.5, 15.5, 64, 32))
    ds = SnippetDataset([seq], [Snippet(0, 0, 1, 2), Snippet(0, 2, 3, 4)], (64, 32), augment=False)
    trainer = Trainer(model.cfg, TrainConfig(batch=2), ds, adapt_data["base"] / "head-none", workers=0)
    trainer.load_networks(model)
    before = trainer.pose_net.decoder.out.fc.weight.detach().clone()
    rec = fit_pose_head(trainer, ds, {0: np.zeros((2, 13)), 1: np.zeros((2, 13))}, np.full((2, 2), np.nan))
    assert not rec["fitted"] and "too few" in rec["reason"]
    assert torch.equal(trainer.pose_net.decoder.out.fc.weight, before)


def test_a_network_that_agrees_with_the_video_is_left_as_it_is(adapt_data):
    """Two-view records made from the network's own rotations (no GPS): nothing to fix, nothing fitted or frozen."""
    from kornia.geometry.conversions import axis_angle_to_rotation_matrix

    trainer, ds = _random_snippets(adapt_data, "head-agree", 2, 10)
    _, out = head_features(trainer, ds, flip=False)
    R = axis_angle_to_rotation_matrix(torch.from_numpy(out[..., :3].reshape(-1, 3)).float()).numpy().reshape(-1, 2, 9)
    t = out[..., 3:] / np.linalg.norm(out[..., 3:], axis=-1, keepdims=True)
    records = {i: np.concatenate([np.ones((2, 1)), R[i], t[i]], axis=1) for i in range(len(ds))}
    before = trainer.pose_net.decoder.out.fc.weight.detach().clone()
    rec = fit_pose_head(trainer, ds, records, np.full((len(ds), 2), np.nan))
    assert not rec["fitted"] and "agrees" in rec["reason"]
    assert torch.equal(trainer.pose_net.decoder.out.fc.weight, before)
    assert all(p.requires_grad for p in trainer.pose_net.parameters())


def test_the_pose_loss_runs_only_where_the_head_was_fitted():
    from types import SimpleNamespace

    from dlnet_cli.adapt.extra import TwoViewPoseLoss
    from dlnet_cli.adapt.options import AdaptOptions
    from dlnet_cli.adapt.run import _extra_losses
    from dlnet_cli.config import ModelConfig

    trainer = SimpleNamespace(model_cfg=ModelConfig(), params=[])
    opts = AdaptOptions()

    def has_pose_loss(head):
        extra = _extra_losses(trainer, opts, False, head)
        return extra is not None and any(isinstance(x, TwoViewPoseLoss) for x in extra.losses)

    assert has_pose_loss({"fitted": True})
    assert not has_pose_loss({"fitted": False, "reason": "agrees"}) and not has_pose_loss(None)
    opts = opts.replace(pose_geometry=0.0)
    assert not has_pose_loss({"fitted": True})


def test_keep_unknown_holds_the_sides_without_two_view_poses_where_they_were(adapt_data):
    """Half the snippets without a two-view pose: a weakly pulled fit with ``keep_unknown`` reproduces the yaws of
    the others and leaves the network's outputs on those as they were."""
    trainer, ds = _random_snippets(adapt_data, "head-keep", 3, 12)
    _, before = head_features(trainer, ds, flip=False)
    known = np.arange(len(ds)) % 2 == 0
    yaws = np.linspace(-0.05, 0.05, len(ds))
    records = {i: _yaw_record(float(yaws[i]), [0.0, 0.0, 1.0], ok=float(known[i])) for i in range(len(ds))}
    rec = fit_pose_head(trainer, ds, records, np.full((len(ds), 2), np.nan), (1e-6,), keep_unknown=True)
    assert rec["fitted"] and rec["kept_as_they_were"] == 2 * 2 * int((~known).sum())  # sides x (as given, flipped)
    _, after = head_features(trainer, ds, flip=False)
    assert np.abs(after[known, :, 1] - yaws[known, None]).max() < 0.01  # radians of yaw
    assert np.abs(after[~known] - before[~known]).max() < 0.01 * max(np.abs(before).max(), 1e-3) + 1e-4
