"""Step lengths the video proves: a baseline ratio against a drive whose step doubles, the chained fusion in closed
form, its outlier gate, and its fallback when too few ratios exist."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from dlnet_cli.adapt.step_lengths import RatioParams, baseline_ratio, chain_lengths
from dlnet_cli.io.intrinsics import load_intrinsics
from dlnet_cli.train.dataset import Snippet


@pytest.fixture(scope="module")
def doubling(tmp_path_factory):
    """Positions 0-3 of a 10 m/s drive (1 m a frame) are frames 0, 1, 2, 4: the step 2 -> 3 is 2 m."""
    from dlnet_cli.synth import render_drive

    d = render_drive(tmp_path_factory.mktemp("ratio") / "d", frames=5, seed=31, size=(416, 128), progress=False)
    read = [cv2.cvtColor(cv2.imread(str(d / "frames" / f"{i:06d}.png")), cv2.COLOR_BGR2RGB) for i in range(5)]
    return {0: read[0], 1: read[1], 2: read[2], 3: read[4]}, load_intrinsics(d / "K.txt").K


def test_the_baseline_ratio_of_a_doubled_step_is_two(doubling):
    frames, K = doubling
    equal = baseline_ratio(frames, Snippet(0, 0, 1, 2), K, 1)
    double = baseline_ratio(frames, Snippet(0, 1, 2, 3), K, 1)
    assert equal is not None and double is not None
    assert abs(equal[0]) < 0.03 and abs(double[0] - np.log(2.0)) < 0.03, (equal, double)
    assert 0 < double[1] <= RatioParams().max_se
    assert baseline_ratio(frames, Snippet(0, 2, 3, 4), K, 1) is None  # position 4 is not in the video


def _chain(n: int) -> list[Snippet]:
    return [Snippet(0, p - 1, p, p + 1) for p in range(1, n + 1)]  # steps (p-1, p): 0 .. n


TRUE = np.array([1.0, 1.0, 1.0, 2.0, 2.0, 2.0, 2.0, 2.0])  # steps 0..7 of snippets 1..7
NOISE = np.array([1.06, 0.95, 1.02, 0.97, 1.04, 0.93, 1.05, 0.99])


def test_exact_ratios_give_the_true_lengths_at_the_networks_scale():
    sn = _chain(7)
    net_step = 0.03 * TRUE * NOISE
    net = np.stack([1.1 * net_step[:-1], net_step[1:]], axis=1)  # its prev sides 10 % longer than its next sides
    log_ratio = np.log(TRUE[1:] / TRUE[:-1])
    lengths, rec = chain_lengths(sn, net, log_ratio, np.full(7, 1e-4))
    assert rec["ratios"] == rec["ratios_used"] == 7
    assert rec["network_side_bias"] == pytest.approx(np.median(np.log(1.1) - np.diff(np.log(NOISE))), abs=1e-4)
    # the ratios hold exactly, both sides of a step get one length; the one free scale is the least-squares fit
    # to the network's logs, each step's the mean of the sides that see it (steps 0 and 7: one side each)
    prior = np.log(net_step) + np.r_[np.log(1.1), np.full(6, 0.5 * np.log(1.1)), 0.0]
    scale = np.exp(np.mean(prior - np.log(TRUE)))
    assert lengths == pytest.approx(np.stack([TRUE[:-1], TRUE[1:]], axis=1) * scale, rel=1e-6)


def test_a_ratio_far_from_the_networks_is_left_out():
    sn = _chain(7)
    net_step = 0.03 * TRUE * NOISE
    net = np.stack([net_step[:-1], net_step[1:]], axis=1)
    log_ratio, se = np.log(TRUE[1:] / TRUE[:-1]), np.full(7, 1e-4)
    bad = log_ratio.copy()
    bad[3] += 0.7  # a wrong triangulation: the step 4 -> 5 twice what it is
    lengths, rec = chain_lengths(sn, net, bad, se)
    assert rec["ratios"] == 7 and rec["ratios_used"] == 6
    without = log_ratio.copy()
    without[3] = np.nan  # the same chain with no ratio at all for that snippet
    expected, _ = chain_lengths(sn, net, without, se)
    assert lengths == pytest.approx(expected, rel=1e-3)
    # steps 0-3 and 4-7 each keep their exact ratios; only the two blocks' scales come from the network
    assert lengths[:3, 1] / lengths[:3, 0] == pytest.approx(TRUE[1:4] / TRUE[:3], rel=1e-3)


def test_too_few_ratios_leave_the_networks_lengths():
    sn = _chain(7)
    net = np.stack([0.03 * NOISE[:-1], 0.03 * NOISE[1:]], axis=1)
    log_ratio = np.full(7, np.nan)
    log_ratio[:4] = 0.0
    lengths, rec = chain_lengths(sn, net, log_ratio, np.full(7, 1e-3))
    assert np.array_equal(lengths, net) and rec["ratios_used"] == 0 and "fewer than 5" in rec["note"]
