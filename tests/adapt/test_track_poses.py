"""Two-view poses from feature tracks: they agree with the exact GT poses of a synthetic drive, the flip of a record
is the pose of the mirrored frames, a still camera gives none; the loss of the pose net against them by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from dlnet_cli.adapt.extra import TwoViewPoseLoss, two_view_pose_error
from dlnet_cli.adapt.track_poses import flip_pose_record, snippet_pose, snippet_poses
from dlnet_cli.train.dataset import Snippet


def _angle_deg(R: np.ndarray) -> float:
    return math.degrees(math.acos(np.clip((np.trace(R) - 1) / 2, -1, 1)))


@pytest.fixture(scope="module")
def drives():
    """Two 9-frame synthetic city drives with traffic (training seeds 60, 62: straight and turning; 416x128):
    (K, clean renders by position, camera-to-world GT poses)."""
    from dlnet_cli.synth import SynthDrive
    from dlnet_cli.synth.spec import WorldSpec

    out = []
    for seed in (60, 62):
        d = SynthDrive(seed=seed, frames=9, size=(416, 128), spec=WorldSpec("city", traffic=True))
        out.append((d.K, {i: d.render_frame(i).clean for i in range(9)}, [d.pose(i) for i in range(9)]))
    return out


def test_two_view_poses_match_the_gt(drives):
    rot, dirs, turned = [], [], []
    for K, frames, poses in drives:
        for sn in (Snippet(0, 3, 4, 5), Snippet(0, 2, 4, 6)):
            rec = snippet_pose(frames, sn, K, 1)
            assert rec.shape == (2, 13) and rec.dtype == np.float32
            for row, src in enumerate((sn.prev, sn.next)):
                assert rec[row, 0] == 1.0
                G = np.linalg.inv(poses[src]) @ poses[sn.target]  # T_src_tgt: X_src = R X_tgt + t
                R, t = rec[row, 1:10].reshape(3, 3).astype(np.float64), rec[row, 10:].astype(np.float64)
                assert np.allclose(R @ R.T, np.eye(3), atol=1e-5) and abs(np.linalg.norm(t) - 1) < 1e-5
                rot.append(_angle_deg(R.T @ G[:3, :3]))
                dirs.append(math.degrees(math.acos(np.clip(t @ G[:3, 3] / np.linalg.norm(G[:3, 3]), -1, 1))))
                turned.append(_angle_deg(G[:3, :3]))
    assert max(turned) > 2.0  # seed 62 turns: a rotation the pose network must learn
    assert np.median(rot) < 0.1 and max(rot) < 0.5, rot  # degrees
    assert np.median(dirs) < 2.0 and max(dirs) < 10.0, dirs


def test_flip_record_is_the_pose_of_the_mirrored_frames():
    rng = np.random.default_rng(0)
    from kornia.geometry.conversions import axis_angle_to_rotation_matrix

    R = axis_angle_to_rotation_matrix(torch.tensor([[0.05, -0.3, 0.02]], dtype=torch.float64))[0].numpy()
    t = np.array([0.2, -0.05, -0.97])
    t /= np.linalg.norm(t)
    rec = np.concatenate([[1.0], R.ravel(), t])[None].repeat(2, 0).astype(np.float32)
    X = rng.uniform(-5, 5, (20, 3)) + [0, 0, 12]  # points in the target camera
    F = np.diag([-1.0, 1.0, 1.0])  # mirroring the image mirrors the camera's x axis
    f = flip_pose_record(rec)
    Rf, tf = f[0, 1:10].reshape(3, 3).astype(np.float64), f[0, 10:].astype(np.float64)
    assert np.allclose((X @ F.T) @ Rf.T + tf, (X @ R.T + t) @ F.T, atol=1e-5)
    assert np.allclose(flip_pose_record(f), rec, atol=1e-7) and (f[:, 0] == 1).all()


def test_a_still_camera_gives_no_pose(drives):
    K, frames, _ = drives[0]
    still = {p: frames[4] for p in (3, 4, 5)}
    assert not snippet_pose(still, Snippet(0, 3, 4, 5), K, 1)[:, 0].any()
    flat = {p: np.full((128, 416, 3), 90, np.uint8) for p in (3, 4, 5)}
    assert not snippet_pose(flat, Snippet(0, 3, 4, 5), K, 1).any()
    poses, rec = snippet_poses(still, [Snippet(0, 3, 4, 5)], K, 1)
    assert rec["sides_kept"] == 0 and rec["sides"] == 2 and rec["median_rotation_deg"] is None


def _pose(axis_angle, t) -> torch.Tensor:
    from kornia.geometry.conversions import axis_angle_to_rotation_matrix

    T = torch.eye(4)[None].repeat(len(t), 1, 1)
    T[:, :3, :3] = axis_angle_to_rotation_matrix(torch.tensor(axis_angle, dtype=torch.float32))
    T[:, :3, 3] = torch.tensor(t, dtype=torch.float32)
    return T


def test_pose_loss_by_hand():
    theta = 0.1  # radians about the camera's y axis
    pred = [_pose([[0, 0, 0]], [[0, 0, -3.0]]), _pose([[0, 0, 0]], [[0, 0, 2.0]])]
    ref = torch.zeros(1, 2, 13)
    ref[0, 0, 0], ref[0, 1, 0] = 1, 1
    ref[0, 0, 1:10] = _pose([[0, theta, 0]], [[0, 0, 0]])[0, :3, :3].reshape(9)
    ref[0, 0, 10:] = torch.tensor([0, 0, -1.0])  # same direction: 0 (the length 3 m is free)
    ref[0, 1, 1:10] = torch.eye(3).reshape(9)
    ref[0, 1, 10:] = torch.tensor([1.0, 0, 0])  # 90 degrees off: chordal sqrt 2
    rot, direction = two_view_pose_error(pred, ref)
    assert rot.tolist() == pytest.approx([2 * math.sin(theta / 2), 0.0], abs=1e-5)
    assert direction.tolist() == pytest.approx([0.0, math.sqrt(2)], abs=1e-5)
    loss, terms = TwoViewPoseLoss(0.5)({"two_view_pose": ref}, {}, pred)
    expected = 0.5 * (2 * math.sin(theta / 2) + math.sqrt(2)) / 2
    assert float(loss) == pytest.approx(expected, abs=1e-5) and set(terms) == {"pose_rot", "pose_dir"}
    ref[0, 1, 0] = 0  # a side not kept adds nothing
    loss, _ = TwoViewPoseLoss(0.5)({"two_view_pose": ref}, {}, pred)
    assert float(loss) == pytest.approx(0.5 * 2 * math.sin(theta / 2), abs=1e-5)
    ref[..., 0] = 0
    loss, terms = TwoViewPoseLoss(0.5)({"two_view_pose": ref}, {}, pred)
    assert float(loss) == 0 and terms == {}
    loss, terms = TwoViewPoseLoss(0.5)({}, {}, pred)
    assert float(loss) == 0 and terms == {}


def test_pose_loss_pulls_the_rotation_towards_the_reference():
    aa = torch.zeros(1, 3, requires_grad=True)
    from kornia.geometry.conversions import axis_angle_to_rotation_matrix

    ref = torch.zeros(1, 2, 13)
    ref[..., 0] = 1
    ref[0, :, 1:10] = _pose([[0, 0.05, 0]], [[0, 0, 0]])[0, :3, :3].reshape(9)
    ref[0, :, 10:] = torch.tensor([0, 0, 1.0])
    opt = torch.optim.SGD([aa], lr=0.002)  # the loss is L1-like: a step of ~lr a rad, so lr bounds the residual
    for _ in range(200):
        T = torch.eye(4)[None].clone()
        T[:, :3, :3] = axis_angle_to_rotation_matrix(aa)
        T[:, 2, 3] = 1.0
        loss, _ = TwoViewPoseLoss(1.0)({"two_view_pose": ref}, {}, [T, T])
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert aa.detach()[0].tolist() == pytest.approx([0, 0.05, 0], abs=3e-3)
