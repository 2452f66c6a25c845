"""`dlnet eval depth` / `dlnet eval trajectory`: normal runs (CliRunner) and user errors (subprocess, exit 2)."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

import dlnet_cli.evaluate.depth as evaluate_depth_module
from dlnet_cli.cli.app import app
from dlnet_cli.inference.predictor import FramePredictor

runner = CliRunner()
REPO = Path(__file__).resolve().parents[2]

# evo 1.38 on ../shared/data/trajectories (see tests/evaluate/test_trajectory_metrics.py for the live comparison)
EVO_KITTI_SIM3_ATE = 0.9377090736114023
EVO_TUM_SE3_ATE = 0.013470088849733684
EVO_TUM_SE3_RPE10_TRANS = 0.014040676
EVO_TUM_SE3_RPE10_ROT = 0.6747777477


def _dlnet(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "dlnet_cli", *args], capture_output=True, text=True, cwd=REPO, timeout=120
    )


def _assert_user_error(proc: subprocess.CompletedProcess, needle: str) -> None:
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("dlnet: error:"), proc.stderr
    assert needle in lines[0], lines[0]


# ------------------------------------------------------------------------------------------------------ trajectory


def test_trajectory_kitti_json_and_plot(data_dir: Path, tmp_path: Path) -> None:
    d = data_dir / "trajectories"
    plot = tmp_path / "plots" / "traj.png"
    res = runner.invoke(
        app, ["eval", "trajectory", str(d / "KITTI_00_ORB.txt"), str(d / "KITTI_00_gt.txt"), "--json",
              "--plot", str(plot)],
    )
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert out["ate_rmse"] == pytest.approx(EVO_KITTI_SIM3_ATE, rel=1e-6)
    assert out["matched"] == 4541 and out["align"] == "sim3"
    assert out["scale"] == pytest.approx(1.0047, abs=1e-4)
    for key in ("rpe_trans_rmse", "rpe_rot_rmse_deg", "kitti_t_err", "kitti_r_err", "snippet_ate_mean"):
        assert out[key] > 0
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p.name for p in plot.parent.iterdir()] == ["traj.png"]  # no temp file left


def test_trajectory_tum_table(data_dir: Path) -> None:
    d = data_dir / "trajectories"
    args = [str(d / "freiburg1_xyz-rgbdslam.txt"), str(d / "freiburg1_xyz-groundtruth.txt"), "--align", "se3"]
    res = runner.invoke(app, ["eval", "trajectory", *args, "--delta", "10", "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert out["matched"] == 785 and out["association"] == "timestamps" and out["scale"] == 1.0
    assert out["ate_rmse"] == pytest.approx(EVO_TUM_SE3_ATE, rel=1e-6)
    assert out["rpe_trans_rmse"] == pytest.approx(EVO_TUM_SE3_RPE10_TRANS, rel=1e-6)
    assert out["rpe_rot_rmse_deg"] == pytest.approx(EVO_TUM_SE3_RPE10_ROT, rel=1e-6)
    assert out["kitti_t_err"] is None  # 8 m of path: no 100 m segment
    res = runner.invoke(app, ["eval", "trajectory", *args, "--format", "tum"])
    assert res.exit_code == 0, res.output
    assert "ATE RMSE" in res.stdout and "785 matched" in res.stdout


def test_trajectory_bad_inputs(data_dir: Path, tmp_path: Path) -> None:
    d = data_dir / "trajectories"
    short = tmp_path / "short.txt"
    short.write_text("".join((d / "KITTI_00_ORB.txt").read_text().splitlines(keepends=True)[:100]))
    _assert_user_error(_dlnet("eval", "trajectory", str(short), str(d / "KITTI_00_gt.txt")), "frame counts differ")

    shifted = tmp_path / "shifted.txt"
    rows = np.loadtxt(d / "freiburg1_xyz-rgbdslam.txt", comments="#")
    rows[:, 0] += 1000.0
    np.savetxt(shifted, rows, fmt="%.6f")
    _assert_user_error(
        _dlnet("eval", "trajectory", str(shifted), str(d / "freiburg1_xyz-groundtruth.txt")), "no timestamps"
    )

    bad = tmp_path / "bad.txt"
    bad.write_text("1 2 3 4 5\n6 7 8 9 10\n")
    _assert_user_error(_dlnet("eval", "trajectory", str(bad), str(d / "KITTI_00_gt.txt")), "expected TUM")
    _assert_user_error(
        _dlnet("eval", "trajectory", str(d / "KITTI_00_gt.txt"), str(d / "KITTI_00_gt.txt"), "--format", "tum"),
        "expected 8 numbers",
    )


# ----------------------------------------------------------------------------------------------------------- depth


def _plane_gt(h: int, w: int, k: int) -> np.ndarray:
    """A dense road-like depth map: depth grows towards the horizon, 0 (sky) in the top third."""
    rows = np.arange(h, dtype=np.float32)[:, None]
    horizon = h / 3
    with np.errstate(divide="ignore"):
        d = np.where(rows > horizon + 1, 30.0 / (rows - horizon) + 1.0 + 0.5 * k, 0.0)  # < 40 m: 2x stays < 80
    return np.repeat(d, w, axis=1).astype(np.float32)


def _folder(tmp_path: Path, n: int = 3, h: int = 48, w: int = 160) -> tuple[Path, Path, list[np.ndarray]]:
    frames, gtdir = tmp_path / "frames", tmp_path / "gt" / "depth"
    frames.mkdir(parents=True)
    gtdir.mkdir(parents=True)
    gts = []
    for i in range(n):
        rgb = np.full((h, w, 3), 60, np.uint8)
        rgb[0, 0] = i  # frame id for the fake predictor
        cv2.imwrite(str(frames / f"{i:06d}.png"), rgb)
        g = _plane_gt(h, w, i)
        np.save(gtdir / f"{i:06d}.npy", g)
        gts.append(g)
    return frames, gtdir, gts


def _fake_network(monkeypatch: pytest.MonkeyPatch, provider, model_size: tuple[int, int]) -> None:
    """Replace the network (not the preprocessing): ``provider`` maps model-resolution frames ``(B, h, w, 3)`` to
    depth ``(B, h, w)``, wrapped in the real :class:`FramePredictor` (crop, resize, uncrop) for ``model_size``."""
    monkeypatch.setattr(
        evaluate_depth_module, "network_predictor",
        lambda weights=None, **_options: (FramePredictor(provider, model_size), {"weights": "fake"}),
    )


def _constant(value: float):
    return lambda images, positions: np.full(images.shape[:3], value, np.float32)


@pytest.fixture
def fake_net(monkeypatch: pytest.MonkeyPatch):
    """A network returning ``factor`` x the ground truth of the frame (id in pixel 0,0); the model size is the
    frames' (160x48), so the crop is the whole frame."""
    state: dict = {"gts": [], "factor": 2.0}

    def provider(images: np.ndarray, positions) -> np.ndarray:
        gts = [state["gts"][int(im[0, 0, 0])] for im in images]
        return np.stack([np.where(g > 0, g * state["factor"], 1000.0) for g in gts]).astype(np.float32)

    _fake_network(monkeypatch, provider, (160, 48))
    return state


def test_depth_folder_median_and_metric(tmp_path: Path, fake_net: dict) -> None:
    frames, gtdir, gts = _folder(tmp_path)
    fake_net["gts"] = gts
    base = ["eval", "depth", "--images", str(frames), "--gt", str(gtdir), "--json", "--protocol", "none"]
    res = runner.invoke(app, [*base, "--per-frame"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert out["frames"] == 3 and out["abs_rel"] == pytest.approx(0.0, abs=1e-6) and out["a1"] == 1.0
    assert out["ratio_median"] == pytest.approx(0.5) and out["ratio_std"] == pytest.approx(0.0, abs=1e-6)
    assert [r["name"] for r in out["per_frame"]] == ["000000", "000001", "000002"]
    res = runner.invoke(app, [*base, "--no-median-scaling"])
    out = json.loads(res.stdout)
    assert out["abs_rel"] == pytest.approx(1.0, rel=1e-5) and out["ratio_median"] is None

    worst = tmp_path / "worst.png"
    fake_net["factor"] = 1.0
    res = runner.invoke(app, ["eval", "depth", "--images", str(frames), "--gt", str(gtdir), "--worst-png",
                              str(worst), "--worst", "2"])
    assert res.exit_code == 0, res.output
    assert "AbsRel" in res.stdout and "eigen protocol" in res.stdout
    img = cv2.imread(str(worst))
    assert img.shape == (2 * 48, 3 * 160, 3)


def test_depth_seven_scenes_same_folder(data_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    src = data_dir / "7scenes" / "frames"
    for i in range(2):
        for kind in ("color.jpg", "depth.png", "pose.txt"):
            shutil.copy(src / f"frame-{i:06d}.{kind}", tmp_path / f"frame-{i:06d}.{kind}")
    _fake_network(monkeypatch, _constant(3.0), (160, 120))
    res = runner.invoke(app, ["eval", "depth", "--images", str(tmp_path), "--gt", str(tmp_path), "--gt-scale",
                              "1000", "--protocol", "none", "--max-depth", "10", "--json", "--per-frame"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert out["frames"] == 2 and out["max_depth"] == 10.0
    assert [r["name"] for r in out["per_frame"]] == ["frame-000000.color", "frame-000001.color"]
    assert 0.0 < out["abs_rel"] < 1.0 and 0.5 < out["ratio_median"] < 2.0


def test_depth_video(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from dlnet_cli.io.video_writer import VideoWriter

    video = tmp_path / "video.mp4"
    with VideoWriter(video, fps=10) as vw:
        for _ in range(4):
            vw.write(np.full((48, 160, 3), 90, np.uint8))
    gtdir = tmp_path / "gt"
    gtdir.mkdir()
    for i in (1, 3):  # ground truth for frames 1 and 3 only
        np.save(gtdir / f"{i:06d}.npy", np.full((48, 160), 5.0 + i, np.float32))
    _fake_network(monkeypatch, _constant(2.0), (80, 24))
    res = runner.invoke(app, ["eval", "depth", "--video", str(video), "--gt", str(gtdir), "--protocol", "none",
                              "--json", "--per-frame"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert [r["name"] for r in out["per_frame"]] == ["000001", "000003"]
    assert out["abs_rel"] == pytest.approx(0.0, abs=1e-6)
    assert out["ratio_median"] == pytest.approx(3.5)  # per-frame ratios 6/2 and 8/2


def test_depth_kitti_split(
    data_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, fake_kitti_raw
) -> None:

    split = fake_kitti_raw(tmp_path, data_dir / "kitti-object-lidar")
    _fake_network(monkeypatch, _constant(10.0), (416, 128))
    res = runner.invoke(app, ["eval", "depth", "--kitti-root", str(tmp_path), "--split", str(split), "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert out["frames"] == 1 and out["protocol"] == "eigen" and out["max_depth"] == 80.0
    assert 0.0 < out["abs_rel"] < 1.0


def test_depth_real_network(tmp_path: Path) -> None:
    """The real predictor path: an untrained DLNet saved with weights.save_weights, evaluated on 2 frames."""
    from dlnet_cli.config import ModelConfig
    from dlnet_cli.models.build import build_depth_net
    from dlnet_cli.models.weights import save_weights

    cfg = ModelConfig()
    w = tmp_path / "net.safetensors"
    save_weights(w, cfg, build_depth_net(cfg), None)
    frames, gtdir, _ = _folder(tmp_path, n=2)
    res = runner.invoke(app, ["eval", "depth", "--weights", str(w), "--images", str(frames), "--gt", str(gtdir),
                              "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert out["frames"] == 2 and out["model"]["resolution"] == "416x128" and np.isfinite(out["abs_rel"])


def test_depth_bad_inputs(tmp_path: Path) -> None:
    frames, gtdir, _ = _folder(tmp_path, n=3)
    _assert_user_error(_dlnet("eval", "depth", "--gt", str(gtdir)), "exactly one input")
    other = tmp_path / "other"
    other.mkdir()
    for i in range(2):
        np.save(other / f"x{i}.npy", np.ones((4, 4), np.float32))
    _assert_user_error(_dlnet("eval", "depth", "--images", str(frames), "--gt", str(other)), "counts differ")


def test_depth_intrinsics_with_distortion(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """-K reaches the predictor (the undistortion itself: tests/inference/test_predictor_undistort.py); without -K
    a K.txt with distortion beside the frames folder gets a one-line warning; a malformed -K is a one-line error."""
    frames, gtdir, _ = _folder(tmp_path, n=2)
    seen: list = []

    def predictor(weights=None, intrinsics=None, **_options):
        seen.append(intrinsics)
        return FramePredictor(_constant(5.0), (160, 48), intrinsics=intrinsics), {"weights": "fake"}

    monkeypatch.setattr(evaluate_depth_module, "network_predictor", predictor)
    k_txt = tmp_path / "K.txt"
    k_txt.write_text("100 0 79.5\n0 100 23.5\n0 0 1\ndist -0.2 0.05 0 0 0\n")
    base = ["eval", "depth", "--images", str(frames), "--gt", str(gtdir), "--json", "--protocol", "none"]
    res = runner.invoke(app, base)
    assert res.exit_code == 0, res.output
    assert seen[-1] is None and f"pass -K {k_txt}" in res.stderr
    res = runner.invoke(app, [*base, "-K", str(k_txt)])
    assert res.exit_code == 0, res.output
    assert seen[-1].has_distortion and seen[-1].dist[0] == pytest.approx(-0.2) and "lens distortion" not in res.stderr
    bad = tmp_path / "bad.txt"
    bad.write_text("1 2 3\n")
    _assert_user_error(_dlnet("eval", "depth", "--images", str(frames), "--gt", str(gtdir), "-K", str(bad)), str(bad))
