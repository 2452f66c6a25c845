"""Step lengths the video proves: chord ratios against a drive whose step doubles, the fusion on exact ratios of a
straight and a turning drive, its outlier rejection, and its fallback when too few ratios exist."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from dlnet_cli.adapt.step_lengths import (
    ChordRatio,
    LengthParams,
    StepGeometry,
    fuse_lengths,
    step_geometry,
    target_ratios,
)
from dlnet_cli.io.intrinsics import load_intrinsics
from dlnet_cli.train.dataset import Snippet


@pytest.fixture(scope="module")
def doubling(tmp_path_factory):
    """Positions 0-5 of a 10 m/s drive (1 m a frame) are frames 0, 1, 2, 4, 6, 8: steps of 1, 1, 2, 2, 2 m."""
    from dlnet_cli.synth import render_drive

    d = render_drive(tmp_path_factory.mktemp("ratio") / "d", frames=9, seed=31, size=(416, 128), progress=False)
    read = [cv2.cvtColor(cv2.imread(str(d / "frames" / f"{i:06d}.png")), cv2.COLOR_BGR2RGB) for i in range(9)]
    return {p: read[f] for p, f in enumerate((0, 1, 2, 4, 6, 8))}, load_intrinsics(d / "K.txt").K


def test_chord_ratios_of_a_doubled_step(doubling):
    frames, K = doubling
    chords = {0: 0.0, -1: 1.0, -2: 2.0, 1: 2.0, 2: 4.0, 3: 6.0}  # target 2: distances to positions 2 + s
    got = {(r.a, r.b): r for r in target_ratios(frames, 2, K, 1)}
    assert {(-1, 1), (-2, 1), (1, 2), (-2, 2)} <= set(got), sorted(got)  # 6 m ahead (span 3) may not be kept
    for (a, b), r in got.items():
        assert r.log_ratio == pytest.approx(np.log(chords[b] / chords[a]), abs=0.03), (a, b, r)
        assert 0 < r.se <= LengthParams().max_se
    assert all(r.a > -3 for r in got.values())  # position -1 is not in the video
    assert target_ratios(frames, 7, K, 1) == []  # nor is position 7


def _chain(n: int) -> list[Snippet]:
    return [Snippet(0, p - 1, p, p + 1) for p in range(1, n)]  # steps 0 .. n - 1


TRUE = np.array([1.0, 1.0, 1.0, 2.0, 2.0, 2.0, 2.0, 2.0, 1.5, 1.5])  # steps 0..9 of snippets 1..9
NOISE = np.array([1.06, 0.95, 1.02, 0.97, 1.04, 0.93, 1.05, 0.99, 1.03, 0.96])


def _geometry(yaw_deg: float, net: np.ndarray) -> StepGeometry:
    """A drive turning ``yaw_deg`` a step along an arc (each step's direction half-way through its turn), with the
    network's step lengths ``net`` (M,)."""
    m, y = len(net), np.radians(yaw_deg)
    Q = np.array([[np.cos(y), 0, np.sin(y)], [0, 1, 0], [-np.sin(y), 0, np.cos(y)]])
    d = np.array([np.sin(y / 2), 0.0, np.cos(y / 2)])
    sides = np.stack([np.arange(m - 1), np.arange(1, m)], axis=1)
    return StepGeometry(np.arange(m), np.tile(Q, (m, 1, 1)), np.tile(d, (m, 1)), np.log(net), sides, 1)


def _exact_ratios(geom: StepGeometry, lengths: np.ndarray, spans=(1, 2, 3)) -> list[ChordRatio]:
    """Every chord ratio of the targets 1..M-1 on the drive ``geom`` with the step lengths ``lengths``."""
    W, nodes = np.eye(3), [np.zeros(3)]
    for i in range(len(lengths)):
        nodes.append(nodes[-1] + W @ (lengths[i] * geom.d[i]))
        W = W @ geom.Q[i]
    out = []
    for t in range(1, len(lengths)):
        ok = [s for k in spans for s in (-k, k) if 0 <= t + s <= len(lengths)]
        for a in ok:
            for b in ok:
                if a < b:
                    ba, bb = (np.linalg.norm(nodes[t + s] - nodes[t]) for s in (a, b))
                    out.append(ChordRatio(t, a, b, float(np.log(bb / ba)), 1e-3))
    return out


@pytest.mark.parametrize("yaw", [0.0, 6.0])
def test_exact_ratios_give_the_true_lengths_at_the_networks_scale(yaw):
    net = 0.03 * TRUE * NOISE
    geom = _geometry(yaw, net)
    ratios = _exact_ratios(geom, TRUE)
    scale = np.exp(np.mean(np.log(net / TRUE)))  # one scale: the network's, the ratios cannot see it
    # ratios known to 1e-3 (no noise floor): the true lengths; with the default floor (0.02: a real target's ratios
    # share its tracks' errors) the network's step-to-step changes still pull a little
    for floor, tol in ((1e-3, 2e-3), (LengthParams().floor, 1e-2)):
        lengths, rec = fuse_lengths(geom, ratios, LengthParams(floor=floor))
        assert rec["ratios"] == rec["ratios_used"] == len(ratios)
        assert lengths[:, 1] / TRUE[1:] == pytest.approx(np.full(len(TRUE) - 1, scale), rel=tol), floor
        assert lengths[1:, 0] == pytest.approx(lengths[:-1, 1], rel=1e-9)  # a step two snippets share: one length


def test_a_wrong_ratio_is_left_out():
    net = 0.03 * TRUE * NOISE
    geom = _geometry(3.0, net)
    ratios = _exact_ratios(geom, TRUE)
    bad = list(ratios)
    k = next(i for i, r in enumerate(ratios) if (r.target, r.a, r.b) == (5, -1, 1))
    bad[k] = ChordRatio(5, -1, 1, ratios[k].log_ratio + 0.7, 1e-3)  # a wrong triangulation: step 5 twice as long
    lp = LengthParams(floor=1e-3)
    lengths, rec = fuse_lengths(geom, bad, lp)
    assert rec["ratios_used"] == len(ratios) - 1
    expected, _ = fuse_lengths(geom, ratios[:k] + ratios[k + 1:], lp)
    assert lengths == pytest.approx(expected, rel=1e-3)
    assert lengths[:, 1] / TRUE[1:] == pytest.approx(np.full(len(TRUE) - 1, lengths[0, 1] / TRUE[1]), rel=3e-3)


def test_too_few_ratios_leave_the_networks_lengths():
    net = 0.03 * NOISE
    geom = _geometry(0.0, net)
    few = _exact_ratios(geom, TRUE, spans=(1,))[:4]
    lengths, rec = fuse_lengths(geom, few)
    assert np.array_equal(lengths, np.exp(np.log(net))[geom.sides]) and rec["ratios_used"] == 0
    assert "fewer than 5" in rec["note"]


def test_step_geometry_takes_two_view_poses_and_the_network_elsewhere():
    """Both sides of a straight 1 m-a-step drive, in the convention ``X_s = R X_t + t``: the next side's
    translation is ``-d`` (the target seen from ahead), the prev side's ``+d``; snippet 1 has no two-view pose on its
    next side, so the step 2 -> 3 comes from snippet 2's prev side, and a step no two-view pose sees from the
    network."""
    sn = _chain(4)  # targets 1, 2, 3; steps 0, 1, 2, 3
    rec = np.zeros((3, 2, 13), np.float32)
    for i in range(3):
        for side, t in ((0, [0, 0, 1.0]), (1, [0, 0, -1.0])):
            rec[i, side] = [1.0, *np.eye(3).ravel(), *t]
    rec[1, 1] = 0.0  # snippet at target 2: no next side
    rec[2, 0] = 0.0  # nor the prev side of target 3: step 2 -> 3 only from the network
    out = np.zeros((3, 2, 6))
    out[..., 3:] = [0.0, 0.0, 0.05]
    out[1, 1, 3:] = [0.0, 0.03, -0.04]  # the network's step 2 -> 3: 5 cm, tilted
    geom = step_geometry(sn, dict(enumerate(rec)), out)
    assert geom.start.tolist() == [0, 1, 2, 3] and geom.sides.tolist() == [[0, 1], [1, 2], [2, 3]]
    assert geom.d[[0, 1, 3]] == pytest.approx(np.tile([0.0, 0.0, 1.0], (3, 1)))
    assert geom.d[2] == pytest.approx([0.0, -0.6, 0.8])  # -R^T t / |t| of the network's next side
    assert np.exp(geom.log_net) == pytest.approx(np.full(4, 0.05))
