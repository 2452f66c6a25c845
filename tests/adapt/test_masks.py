"""The frozen auto-mask: pixels still in the image are left out, and the mask follows the frames' flip."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dlnet_cli.adapt.masks import MaskedSnippets, frozen_masks
from dlnet_cli.adapt.options import AdaptOptions
from dlnet_cli.adapt.replay import Replay
from dlnet_cli.adapt.run import _make_trainer
from dlnet_cli.adapt.video import ArraySequence
from dlnet_cli.geometry.camera import Intrinsics
from dlnet_cli.models.weights import load_weights
from dlnet_cli.train.dataset import Snippet, SnippetDataset

K = Intrinsics(40.0, 40.0, 31.5, 15.5, 64, 32)


def _textured(n: int, still: bool) -> ArraySequence:
    rng = np.random.default_rng(1)
    tex = (rng.random((32, 64 + 3 * n, 3)) * 255).astype(np.uint8)
    return ArraySequence("s", {i: np.ascontiguousarray(tex[:, (0 if still else 3 * i) :][:, :64]) for i in range(n)}, K)


def test_a_scene_still_in_the_image_is_masked_out(adapt_data, tmp_path):
    seq = _textured(3, still=True)  # three identical frames: the identity error is 0 everywhere
    ds = SnippetDataset([seq], [Snippet(0, 0, 1, 2)], (64, 32), augment=False)
    tr = _make_trainer(
        load_weights(adapt_data["w0"]), AdaptOptions(), ds, Replay(None, [], [], 0, tmp_path), tmp_path, "cpu"
    )
    mask = frozen_masks(tr, ds)[0]
    assert mask.shape == (32, 64) and mask.dtype == np.uint8
    assert mask.mean() < 0.05  # the warp of a random-init pose is never exactly the identity
    assert tr.extra_loss is None and tr.step == 0  # the trainer is left as it was


def test_the_mask_follows_the_flip():
    seq = _textured(4, still=False)
    base = SnippetDataset([seq], [Snippet(0, 0, 1, 2), Snippet(0, 1, 2, 3)], (64, 32), augment=True, seed=0)
    left = np.zeros((32, 64), np.uint8)
    left[:, :16] = 1
    ds = MaskedSnippets(base, {0: left, 1: left})
    flips = set()
    for epoch in range(8):
        item = ds[(epoch, 0)]
        plain = torch.from_numpy(seq.frame(1)).permute(2, 0, 1).float() / 255.0
        flipped = not torch.equal(item["frames"][1], plain)
        expected = left[:, ::-1] if flipped else left
        assert torch.equal(item["loss_mask"][0], torch.from_numpy(expected.astype(np.float32)))
        flips.add(flipped)
    assert flips == {True, False}


def test_the_sparse_depth_follows_the_flip_and_the_replay_gets_none():
    from dlnet_cli.adapt.loop import MixedBatches

    seq = _textured(4, still=False)
    base = SnippetDataset([seq], [Snippet(0, 0, 1, 2), Snippet(0, 1, 2, 3)], (64, 32), augment=True, seed=0)
    sparse = np.zeros((32, 64), np.float32)
    sparse[3, 5], sparse[10, 60] = 1.5, 0.5
    ds = MaskedSnippets(base, None, {0: sparse, 1: sparse})
    flips = set()
    for epoch in range(8):
        item = ds[(epoch, 0)]
        assert "loss_mask" not in item
        plain = torch.from_numpy(seq.frame(1)).permute(2, 0, 1).float() / 255.0
        flipped = not torch.equal(item["frames"][1], plain)
        expected = sparse[:, ::-1] if flipped else sparse
        assert torch.equal(item["sparse_depth"][0], torch.from_numpy(np.ascontiguousarray(expected)))
        flips.add(flipped)
    assert flips == {True, False}
    replay = SnippetDataset([_textured(3, still=False)], [Snippet(0, 0, 1, 2)], (64, 32), augment=False)
    b = next(MixedBatches(ds, replay, 2, 1, seed=0))
    assert b["sparse_depth"].shape == (3, 1, 32, 64) and "loss_mask" not in b
    assert float(b["sparse_depth"][2].abs().sum()) == 0.0  # the replay item: no sparse point
    assert sorted(b["sparse_depth"][0][b["sparse_depth"][0] > 0].tolist()) == [0.5, 1.5]


def test_the_two_view_poses_follow_the_flip_and_the_replay_gets_none():
    from dlnet_cli.adapt.loop import MixedBatches
    from dlnet_cli.adapt.track_poses import flip_pose_record

    seq = _textured(4, still=False)
    base = SnippetDataset([seq], [Snippet(0, 0, 1, 2), Snippet(0, 1, 2, 3)], (64, 32), augment=True, seed=0)
    rec = np.zeros((2, 13), np.float32)
    rec[:, 0] = 1
    c, s = np.cos(0.1), np.sin(0.1)
    rec[:, 1:10] = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]).ravel()
    rec[:, 10:] = [0.6, 0.0, 0.8]
    ds = MaskedSnippets(base, None, None, {0: rec, 1: rec})
    flips = set()
    for epoch in range(8):
        item = ds[(epoch, 0)]
        plain = torch.from_numpy(seq.frame(1)).permute(2, 0, 1).float() / 255.0
        flipped = not torch.equal(item["frames"][1], plain)
        expected = flip_pose_record(rec) if flipped else rec
        assert torch.equal(item["two_view_pose"], torch.from_numpy(expected))
        flips.add(flipped)
    assert flips == {True, False}
    assert flip_pose_record(rec)[0, 10] == pytest.approx(-0.6) and flip_pose_record(rec)[0, 3] == pytest.approx(-s)
    replay = SnippetDataset([_textured(3, still=False)], [Snippet(0, 0, 1, 2)], (64, 32), augment=False)
    b = next(MixedBatches(ds, replay, 2, 1, seed=0))
    assert b["two_view_pose"].shape == (3, 2, 13) and float(b["two_view_pose"][2].abs().sum()) == 0.0
    assert (b["two_view_pose"][:2, :, 0] == 1).all()
