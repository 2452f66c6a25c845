"""Mixed batches: every batch holds the video and replay snippets asked for, with their step lengths."""

from __future__ import annotations

import math

import numpy as np
import torch

from dlnet_cli.adapt.loop import LoopResult, MixedBatches
from dlnet_cli.adapt.video import ArraySequence
from dlnet_cli.geometry.camera import Intrinsics
from dlnet_cli.train.dataset import Snippet, SnippetDataset

K = Intrinsics(40.0, 40.0, 31.5, 15.5, 64, 32)


def _ds(n: int, value: int, depth: bool) -> SnippetDataset:
    frames = {i: np.full((32, 64, 3), value + i, np.uint8) for i in range(n)}
    d = {i: np.full((32, 64), 5.0, np.float32) for i in range(n)} if depth else None
    seq = ArraySequence("s", frames, K, d)
    return SnippetDataset([seq], [Snippet(0, t - 1, t, t + 1) for t in range(1, n - 1)], (64, 32), seed=0)


def test_every_batch_mixes_video_and_replay_in_the_asked_numbers():
    video, replay = _ds(6, 0, False), _ds(10, 100, True)  # 4 and 8 snippets
    batches = MixedBatches(
        video, replay, 3, 2, seed=1, video_steps={t: (0.9, 1.1) for t in range(1, 5)}, replay_step_m=[1.5]
    )
    seen = []
    for _ in range(4):
        b = next(batches)
        assert b["frames"].shape == (5, 3, 3, 32, 64)
        assert b["has_depth"].tolist() == [False, False, False, True, True]
        expected = torch.tensor([[0.9, 1.1]] * 3 + [[1.5, 1.5]] * 2)
        assert torch.equal(b["step_m"], expected)  # float32
        seen += b["index"][:3].tolist()
    # without replacement within a pass: the first 4 video samples are the 4 snippets, in some order
    assert sorted(seen[:4]) == [0, 1, 2, 3]


def test_unknown_steps_are_nan_and_replay_can_be_off():
    video = _ds(5, 0, False)
    b = next(MixedBatches(video, None, 2, 2, seed=0))
    assert b["frames"].shape[0] == 2 and torch.isnan(b["step_m"]).all()


def test_loop_result_summary():
    r = LoopResult(steps=4, samples=24, seconds=12.0, losses=[4.0, 3.0, 2.0, 1.0])
    d = r.to_dict()
    assert d["samples_per_s"] == 2.0 and d["train_loss_first_10"] == 2.5 and d["stop_reason"] == "time_budget"
    assert math.isclose(LoopResult().samples_per_s, 0.0)
