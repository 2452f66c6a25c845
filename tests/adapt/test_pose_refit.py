"""The final pose-head fit: which snippets it takes (every target at the base stride), their GPS meters, a fit that
makes a random-init pose network metric on a synthetic drive, and the undo when the photometric error would rise."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dlnet_cli.adapt.pose_refit import refit_pose_head, refit_snippets, refit_steps
from dlnet_cli.adapt.video import ArraySequence, VideoFrames
from dlnet_cli.geometry.camera import Intrinsics
from dlnet_cli.io.gps import GpsTrack
from dlnet_cli.train.dataset import Snippet


def _video(n: int, stride: int, targets: list[int], missing: tuple[int, ...] = ()) -> VideoFrames:
    frames = {i: np.zeros((8, 16, 3), np.uint8) for i in range(n) if i not in missing}
    seq = ArraySequence("v", frames, Intrinsics(10.0, 10.0, 7.5, 3.5, 16, 8))
    times = {i: 0.1 * i for i in frames}
    return VideoFrames(seq, times, {i: i for i in frames}, n, 10.0 * stride, stride, targets, "v")


def test_refit_takes_every_target_at_the_base_stride():
    video = _video(12, 2, targets=list(range(2, 10)), missing=(9,))
    got = [(s.prev, s.target, s.next) for s in refit_snippets(video)]
    # 7 and 9 need frame 9, which is missing
    assert got == [(0, 2, 4), (1, 3, 5), (2, 4, 6), (3, 5, 7), (4, 6, 8), (6, 8, 10)]


def test_refit_steps_are_the_gps_meters_of_both_sides():
    video = _video(6, 1, targets=[1, 2, 3, 4])
    snippets = [Snippet(0, 0, 1, 2), Snippet(0, 2, 3, 4)]
    track = GpsTrack(times=np.array([0.0, 0.2, 10.0]), speeds=np.array([10.0, 20.0, 20.0]), fmt="csv")
    steps = refit_steps(video, snippets, track)
    # 0 -> 0.1 s: 10 -> 15 m/s (1.25 m); 0.1 -> 0.2 s: 15 -> 20 (1.75 m); then 2 m a step
    assert steps == pytest.approx(np.array([[1.25, 1.75], [2.0, 2.0]]), abs=1e-9)
    assert np.isnan(refit_steps(video, snippets, None)).all() and refit_steps(video, snippets, None).shape == (2, 2)


@pytest.fixture(scope="module")
def w128(adapt_data):
    """Random-init tiny weights at the drive's own 128x64 (at 64x32 the corner tracks are too few for two-view
    poses)."""
    from dlnet_cli.config import ModelConfig
    from dlnet_cli.models.build import build_depth_net, build_pose_net
    from dlnet_cli.models.weights import save_weights

    from .conftest import TINY

    cfg = ModelConfig(**{**TINY, "height": 64, "width": 128})
    torch.manual_seed(0)
    path = adapt_data["base"] / "w128.safetensors"
    save_weights(path, cfg, build_depth_net(cfg), build_pose_net(cfg), {"note": "random init"})
    return path


def _setup(adapt_data, weights, name: str):
    from dlnet_cli.adapt.options import AdaptOptions
    from dlnet_cli.adapt.snippets import plan_snippets
    from dlnet_cli.adapt.video import load_video, open_video
    from dlnet_cli.config import TrainConfig
    from dlnet_cli.inference.preprocess import Preprocessor
    from dlnet_cli.io.gps import load_gps
    from dlnet_cli.io.intrinsics import load_intrinsics
    from dlnet_cli.models.weights import load_weights
    from dlnet_cli.train.dataset import SnippetDataset
    from dlnet_cli.train.trainer import Trainer

    drive = adapt_data["drive"]
    model = load_weights(weights)
    src = open_video(drive / "frames", 10.0)
    pre = Preprocessor((src.width, src.height), (model.cfg.width, model.cfg.height), load_intrinsics(drive / "K.txt"))
    opts = AdaptOptions()
    video = load_video(src, pre, opts.max_stride, opts.max_snippets)
    gps = load_gps(drive / "gps.csv")
    plan = plan_snippets(video, opts, gps)
    size = (model.cfg.width, model.cfg.height)
    train = SnippetDataset([video.sequence], plan.train, size, augment=False)
    trainer = Trainer(model.cfg, TrainConfig(batch=2), train, adapt_data["base"] / name, workers=0)
    trainer.load_networks(model)
    return trainer, video, gps


def test_the_refit_makes_the_network_metric_on_the_snippets_it_fitted(adapt_data, w128):
    """A random-init network on a 10 m/s drive (1 m a frame): far from metric before, its steps are the GPS meters
    after on every snippet with two-view poses."""
    from dlnet_cli.adapt.pose_head import head_features
    from dlnet_cli.train.dataset import SnippetDataset

    trainer, video, gps = _setup(adapt_data, w128, "refit")
    snippets = refit_snippets(video)
    ds = SnippetDataset([video.sequence], snippets, (128, 64), augment=False)
    _, out = head_features(trainer, ds, flip=False)
    steps = refit_steps(video, snippets, gps)
    assert np.median(np.abs(np.linalg.norm(out[..., 3:], axis=-1) / steps - 1)) > 0.5
    rec = refit_pose_head(trainer, video, gps, tolerance=float("inf"))
    assert rec["fitted"] and rec["kept"], rec
    assert rec["snippets"] == len(video.targets) and rec["check"]["snippets"] == min(48, len(snippets))
    assert np.isfinite(rec["check"]["photometric_error_after"])
    _, out = head_features(trainer, ds, flip=False)
    ok = np.array([[r[0] > 0 for r in _records(video, snippets)[i]] for i in range(len(snippets))])
    err = np.abs(np.linalg.norm(out[..., 3:], axis=-1) / steps - 1)[ok]
    assert ok.sum() >= 10 and np.median(err) < 0.02, np.median(err)


def _records(video, snippets):
    from dlnet_cli.adapt.track_poses import snippet_poses

    seq = video.sequence
    return snippet_poses(seq.frames, snippets, seq.intrinsics.K, video.base_stride)[0]


def test_a_refit_that_raises_the_photometric_error_is_undone(adapt_data, w128):
    trainer, video, gps = _setup(adapt_data, w128, "refit-undo")
    head = trainer.pose_net.decoder.out.fc
    before = (head.weight.detach().clone(), head.bias.detach().clone())
    rec = refit_pose_head(trainer, video, gps, tolerance=-1.0)  # any error after is a rise
    assert rec["fitted"] and not rec["kept"] and "rose" in rec["reason"]
    assert torch.equal(head.weight, before[0]) and torch.equal(head.bias, before[1])


def test_no_refit_where_the_two_view_poses_cover_too_few_sides(adapt_data, w128, monkeypatch):
    import dlnet_cli.adapt.pose_refit as pr

    real = pr.snippet_poses

    def sparse(*args):
        records, rec = real(*args)
        for i in records:
            if i % 2:  # every other snippet loses both sides
                records[i] = records[i].copy()
                records[i][:, 0] = 0.0
        rec["sides_kept"] = int(sum((r[:, 0] > 0).sum() for r in records.values()))
        return records, rec

    monkeypatch.setattr(pr, "snippet_poses", sparse)
    trainer, video, gps = _setup(adapt_data, w128, "refit-sparse")
    before = {k: v.clone() for k, v in trainer.pose_net.state_dict().items()}
    rec = refit_pose_head(trainer, video, gps, tolerance=float("inf"))
    assert not rec["fitted"] and "of the sides" in rec["reason"], rec
    assert all(torch.equal(v, trainer.pose_net.state_dict()[k]) for k, v in before.items())


def test_no_refit_where_the_snippets_are_not_the_trajectorys():
    """At 30 frames/s (base stride 3) or with a long video's thinned snippets the trajectory chains snippets the
    refit never saw: nothing is fitted (and no network is touched: there is none here)."""
    fast = _video(12, 3, targets=list(range(3, 9)))
    rec = refit_pose_head(None, fast, None)
    assert not rec["fitted"] and "3 frames apart" in rec["reason"]
    thinned = _video(12, 1, targets=[1, 4, 7, 10])
    rec = refit_pose_head(None, thinned, None)
    assert not rec["fitted"] and "4 of the video's 10 snippets" in rec["reason"]


def test_without_gps_the_refit_takes_the_lengths_the_video_proves(adapt_data, w128, monkeypatch):
    """The drive keeps 1 m a frame: with its chord ratios (here the neighbour ones, given exactly: the tiny frames
    have too few common tracks) the refit makes a random-init network's consecutive steps equally long."""
    import dlnet_cli.adapt.pose_refit as pr
    from dlnet_cli.adapt.pose_head import head_features
    from dlnet_cli.adapt.step_lengths import ChordRatio
    from dlnet_cli.train.dataset import SnippetDataset

    monkeypatch.setattr(pr, "chord_ratios", lambda frames, targets, K, s: [ChordRatio(t, -1, 1, 0.0, 1e-3)
                                                                           for t in targets])
    trainer, video, _ = _setup(adapt_data, w128, "refit-ratios")
    snippets = refit_snippets(video)
    ds = SnippetDataset([video.sequence], snippets, (128, 64), augment=False)
    ok = np.array([[r[0] > 0 for r in _records(video, snippets)[i]] for i in range(len(snippets))]).all(axis=1)

    def spread() -> float:
        n = np.linalg.norm(head_features(trainer, ds, flip=False)[1][..., 3:], axis=-1)
        return float(np.median(np.abs(np.log(n[ok, 1] / n[ok, 0]))))

    before = spread()
    rec = refit_pose_head(trainer, video, None, tolerance=float("inf"))
    assert rec["fitted"] and rec["kept"], rec
    lengths = rec["step_lengths"]
    assert lengths["ratios"] == len(snippets) and lengths["ratios_used"] >= 0.8 * len(snippets) and ok.sum() >= 10
    assert before > 0.2 and spread() < 0.02, (before, spread())
