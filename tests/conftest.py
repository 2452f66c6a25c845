"""Shared fixtures: the ../shared data folder, single-threaded torch (2 cores shared by CI), a KITTI-raw tree, a PLY
reader (Open3D)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from dlnet_cli.io.kitti import read_calib_file

torch.set_num_threads(1)

SHARED = Path(__file__).resolve().parents[1].parent / "shared"


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    """``../shared`` beside the checkout (skips tests when it is absent)."""
    if not SHARED.is_dir():
        pytest.skip("../shared is not present")
    return SHARED


@pytest.fixture(scope="session")
def data_dir(shared_dir: Path) -> Path:
    return shared_dir / "data"


def _fake_raw_root(root: Path, obj_dir: Path) -> Path:
    """A KITTI-raw-style tree built from the object frame (same calibration, same scan)."""
    c = read_calib_file(obj_dir / "calib" / "000000.txt")
    date = root / "2011_09_26"
    drive = date / "2011_09_26_drive_0001_sync"
    (drive / "image_02" / "data").mkdir(parents=True)
    (drive / "velodyne_points" / "data").mkdir(parents=True)
    fmt = lambda a: " ".join(f"{v:.12e}" for v in a)  # noqa: E731
    tr = c["Tr_velo_to_cam"].reshape(3, 4)
    (date / "calib_velo_to_cam.txt").write_text(
        f"calib_time: 15-Mar-2012 11:37:16\nR: {fmt(tr[:, :3].ravel())}\nT: {fmt(tr[:, 3])}\n"
    )
    (date / "calib_cam_to_cam.txt").write_text(
        f"calib_time: 09-Jan-2012 13:57:47\nS_rect_02: 1.224000e+03 3.700000e+02\n"
        f"R_rect_00: {fmt(c['R0_rect'])}\nP_rect_02: {fmt(c['P2'])}\n"
    )
    img = cv2.imread(str(obj_dir / "image_2" / "000000.png"))
    cv2.imwrite(str(drive / "image_02" / "data" / "0000000000.png"), img)
    (drive / "velodyne_points" / "data" / "0000000000.bin").write_bytes(
        (obj_dir / "velodyne" / "000000.bin").read_bytes()
    )
    split = root / "test_files.txt"
    split.write_text("2011_09_26/2011_09_26_drive_0001_sync 0000000000 l\n")
    return split


@pytest.fixture
def fake_kitti_raw():
    """``fake_kitti_raw(root, obj_dir) -> split file``: a KITTI-raw tree made from a KITTI object frame."""
    return _fake_raw_root


def _read_cloud(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    """A PLY point cloud as users' tools see it (Open3D): points (N, 3) float64, colors (N, 3) uint8 or None."""
    import open3d as o3d

    pcd = o3d.io.read_point_cloud(str(path))
    pts = np.asarray(pcd.points)
    cols = np.round(np.asarray(pcd.colors) * 255.0).astype(np.uint8) if pcd.has_colors() else None
    return pts, cols


@pytest.fixture(scope="session")
def read_cloud():
    """``read_cloud(path) -> (points (N, 3) float64, colors (N, 3) uint8 or None)``, read with Open3D."""
    return _read_cloud
