"""Trajectory metrics against evo (the oracle) on ../shared/data/trajectories, plus hand-made cases."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dlnet_cli.errors import DlnetError
from dlnet_cli.evaluate.trajectory_metrics import (
    KITTI_LENGTHS,
    associate_timestamps,
    ate,
    kitti_odometry_errors,
    rpe,
    snippet_ate,
    umeyama_alignment,
)
from dlnet_cli.io.trajectories import read_trajectory_kitti, read_trajectory_tum

evo_metrics = pytest.importorskip("evo.core.metrics")
from evo.core import sync  # noqa: E402
from evo.tools import file_interface  # noqa: E402

REL = 1e-6


@pytest.fixture(scope="module")
def traj_dir(data_dir: Path) -> Path:
    return data_dir / "trajectories"


@pytest.fixture(scope="module")
def kitti_pair(traj_dir: Path):
    """(evo ref, evo est, our gt poses, our est poses) for KITTI 00 ORB-SLAM vs ground truth."""
    ref = file_interface.read_kitti_poses_file(str(traj_dir / "KITTI_00_gt.txt"))
    est = file_interface.read_kitti_poses_file(str(traj_dir / "KITTI_00_ORB.txt"))
    ours_gt = read_trajectory_kitti(traj_dir / "KITTI_00_gt.txt")
    return ref, est, ours_gt, read_trajectory_kitti(traj_dir / "KITTI_00_ORB.txt")


@pytest.fixture(scope="module")
def tum_pair(traj_dir: Path):
    """TUM fr1_xyz rgbdslam vs ground truth, associated by evo and by us."""
    ref = file_interface.read_tum_trajectory_file(str(traj_dir / "freiburg1_xyz-groundtruth.txt"))
    est = file_interface.read_tum_trajectory_file(str(traj_dir / "freiburg1_xyz-rgbdslam.txt"))
    ref_s, est_s = sync.associate_trajectories(ref, est, max_diff=0.01)
    tg, pg = read_trajectory_tum(traj_dir / "freiburg1_xyz-groundtruth.txt")
    te, pe = read_trajectory_tum(traj_dir / "freiburg1_xyz-rgbdslam.txt")
    ie, ig = associate_timestamps(te, tg, max_diff=0.01)
    return ref_s, est_s, (tg, pg, ig), (te, pe, ie)


def _evo_ape(ref, est, align: str) -> tuple[float, object]:
    est = copy.deepcopy(est)
    if align != "none":
        est.align(ref, correct_scale=align == "sim3")
    ape = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
    ape.process_data((ref, est))
    return ape.get_statistic(evo_metrics.StatisticsType.rmse), est


def _evo_rpe(ref, est, delta: int, relation) -> float:
    rpe = evo_metrics.RPE(relation, delta=delta, delta_unit=evo_metrics.Unit.frames, all_pairs=True)
    rpe.process_data((ref, est))
    return rpe.get_statistic(evo_metrics.StatisticsType.rmse)


def test_tum_association_matches_evo(tum_pair) -> None:
    ref_s, est_s, (tg, pg, ig), (te, pe, ie) = tum_pair
    assert len(ie) == ref_s.num_poses == 785
    np.testing.assert_array_equal(tg[ig], ref_s.timestamps)
    np.testing.assert_array_equal(te[ie], est_s.timestamps)
    np.testing.assert_allclose(pg[ig], np.array(ref_s.poses_se3), atol=1e-12)
    np.testing.assert_allclose(pe[ie], np.array(est_s.poses_se3), atol=1e-12)


@pytest.mark.parametrize("align", ["se3", "sim3", "none"])
def test_kitti_ate_rpe_match_evo(kitti_pair, align: str) -> None:
    ref, est, gt, pe = kitti_pair
    evo_ate, est_aligned = _evo_ape(ref, est, align)
    ours = ate(pe, gt, align)
    assert ours.rmse == pytest.approx(evo_ate, rel=REL)
    if align == "none":
        return
    for delta in (1, 10) if align == "se3" else (10,):  # evo's RPE loops in Python: keep the run short
        r = rpe(ours.aligned, gt, delta)
        t_evo = _evo_rpe(ref, est_aligned, delta, evo_metrics.PoseRelation.translation_part)
        a_evo = _evo_rpe(ref, est_aligned, delta, evo_metrics.PoseRelation.rotation_angle_deg)
        assert r.trans_stats["rmse"] == pytest.approx(t_evo, rel=REL)
        assert r.rot_stats["rmse"] == pytest.approx(a_evo, rel=REL)


@pytest.mark.parametrize("align", ["se3", "sim3"])
def test_tum_ate_rpe_match_evo(tum_pair, align: str) -> None:
    ref_s, est_s, (tg, pg, ig), (te, pe, ie) = tum_pair
    evo_ate, est_aligned = _evo_ape(ref_s, est_s, align)
    ours = ate(pe[ie], pg[ig], align)
    assert ours.rmse == pytest.approx(evo_ate, rel=REL)
    for delta in (1, 10):
        r = rpe(ours.aligned, pg[ig], delta)
        assert r.trans_stats["rmse"] == pytest.approx(
            _evo_rpe(ref_s, est_aligned, delta, evo_metrics.PoseRelation.translation_part), rel=REL
        )
        assert r.rot_stats["rmse"] == pytest.approx(
            _evo_rpe(ref_s, est_aligned, delta, evo_metrics.PoseRelation.rotation_angle_deg), rel=REL
        )


def test_umeyama_matches_evo_and_recovers_sim3() -> None:
    from evo.core.geometry import umeyama_alignment as evo_umeyama

    rng = np.random.default_rng(0)
    x = rng.normal(size=(50, 3))
    r_true = Rotation.from_rotvec([0.3, -0.2, 0.9]).as_matrix()
    y = 2.5 * x @ r_true.T + np.array([1.0, -2.0, 3.0])
    r, t, s = umeyama_alignment(x, y, with_scale=True)
    np.testing.assert_allclose(r, r_true, atol=1e-10)
    np.testing.assert_allclose(t, [1.0, -2.0, 3.0], atol=1e-10)
    assert s == pytest.approx(2.5)
    y_noisy = y + rng.normal(scale=0.1, size=y.shape)
    for with_scale in (False, True):
        ours = umeyama_alignment(x, y_noisy, with_scale)
        ref = evo_umeyama(x.T, y_noisy.T, with_scale)
        for a, b in zip(ours, ref, strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-12)
    with pytest.raises(DlnetError, match="degenerate"):
        umeyama_alignment(np.zeros((5, 3)), y[:5])


def _line(n: int, step: float = 1.0) -> np.ndarray:
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, 2, 3] = np.arange(n) * step  # driving forward along z
    return poses


def test_kitti_odometry_errors_scale_drift() -> None:
    gt = _line(1000)
    assert kitti_odometry_errors(gt, gt)["t_err"] == pytest.approx(0.0, abs=1e-12)
    est = gt.copy()
    est[:, :3, 3] *= 1.01
    k = kitti_odometry_errors(est, gt)
    # a segment runs to the first frame *beyond* L (L+1 m here): error 0.01 (L+1) / L, averaged over all segments
    per_segment = [
        0.01 * (length + 1) / length
        for first in range(0, 1000, 10)
        for length in KITTI_LENGTHS
        if first + length + 1 < 1000
    ]
    expected = np.mean(per_segment)
    assert k["t_err"] == pytest.approx(expected * 100, rel=1e-6)
    assert k["r_err"] == pytest.approx(0.0, abs=1e-9)
    assert set(k["per_length"]) == {str(v) for v in KITTI_LENGTHS}
    assert kitti_odometry_errors(_line(50), _line(50)) is None  # 49 m < 100 m


def test_kitti_odometry_errors_rotation_drift() -> None:
    gt = _line(300)
    est = gt.copy()
    yaw = np.deg2rad(0.01) * np.arange(300)  # 0.01 deg per frame = 1 deg / 100 m (1 m per frame)
    est[:, :3, :3] = Rotation.from_euler("y", yaw[:, None]).as_matrix()
    k = kitti_odometry_errors(est, gt, lengths=(100, 200))
    # the segment spans L+1 frames: angle 0.01 (L+1) deg over L m
    per_segment = [(n + 1) / n for first in range(0, 300, 10) for n in (100, 200) if first + n + 1 < 300]
    assert k["r_err"] == pytest.approx(np.mean(per_segment), rel=1e-6)


def test_snippet_ate_scale_invariant_and_known_value() -> None:
    gt = _line(20, 0.5)
    est = gt.copy()
    est[:, :3, 3] *= 3.0  # pure scale: optimised away
    s = snippet_ate(est, gt)
    assert s["mean"] == pytest.approx(0.0, abs=1e-12) and s["snippets"] == 19
    # one lateral offset of 0.1 m on the 2nd pose of a 2-pose trajectory: offset-align first, scale 1
    gt2 = _line(2, 1.0)
    est2 = gt2.copy()
    est2[1, 0, 3] = 0.1
    s2 = snippet_ate(est2, gt2)
    # pred (0,0,0),(0.1,0,1): scale = 1/1.01; err = sqrt(sum |scale p - g|^2) / 2
    sc = 1 / 1.01
    expected = np.sqrt((0.1 * sc) ** 2 + (sc - 1) ** 2) / 2
    assert s2["mean"] == pytest.approx(expected, rel=1e-12)


def test_rpe_consecutive_pairs_and_errors() -> None:
    gt = _line(10)
    r = rpe(gt, gt, delta=3, all_pairs=False)
    np.testing.assert_array_equal(r.pairs, [[0, 3], [3, 6], [6, 9]])
    assert len(rpe(gt, gt, delta=3).pairs) == 7
    with pytest.raises(DlnetError, match="delta"):
        rpe(gt, gt, delta=10)
    with pytest.raises(DlnetError, match="matched"):
        ate(gt, gt[:5])


def test_association_semantics() -> None:
    a = np.array([0.0, 0.1, 0.2, 0.3])
    b = np.array([0.005, 0.104, 0.5, 0.299])  # unsorted: linear search
    ie, ig = associate_timestamps(a, b)
    np.testing.assert_array_equal(ie, [0, 1, 3])
    np.testing.assert_array_equal(ig, [0, 1, 3])
    ie, ig = associate_timestamps(a, a + 100.0)
    assert len(ie) == 0
    ie, ig = associate_timestamps(a, a + 100.0, offset=-100.0)
    np.testing.assert_array_equal(ie, ig)
    assert len(ie) == 4
