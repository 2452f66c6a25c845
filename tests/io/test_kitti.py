"""KITTI ground truth: Velodyne scans (object and raw calibration), split lists; and the depth-file reader."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from dlnet_cli.errors import DlnetError
from dlnet_cli.io.depthmaps import read_depth_file
from dlnet_cli.io.kitti import (
    VeloCalibration,
    find_split_file,
    kitti_image_path,
    kitti_velodyne_depth,
    load_velodyne,
    object_calibration,
    project_velodyne,
    raw_calibration,
    read_split_file,
)


@pytest.fixture(scope="module")
def obj_dir(data_dir: Path) -> Path:
    return data_dir / "kitti-object-lidar"


@pytest.fixture(scope="module")
def obj_depth(obj_dir: Path) -> np.ndarray:
    img = cv2.imread(str(obj_dir / "image_2" / "000000.png"))
    h, w = img.shape[:2]
    calib = object_calibration(obj_dir / "calib" / "000000.txt")
    return project_velodyne(load_velodyne(obj_dir / "velodyne" / "000000.bin"), calib, (w, h))


def test_object_frame_projection(obj_depth: np.ndarray) -> None:
    h, w = obj_depth.shape
    assert (h, w) == (370, 1224)
    valid = obj_depth > 0
    ys, _ = np.nonzero(valid)
    assert 10_000 < valid.sum() < 0.1 * h * w  # sparse
    d = obj_depth[valid]
    assert d.min() > 0 and d.max() <= 80
    # the scan covers the lower part of the image: nothing in the top quarter, >99% in the lower 2/3
    # (a few dozen points on an object top at ~11 m land on rows 120-122, just above h/3 = 123)
    assert ys.min() >= h / 4
    assert np.mean(ys >= h / 3) > 0.99


def test_nearest_point_wins() -> None:
    # velodyne x forward, y left, z up -> u = 50 - 100 y / x, v = 50 - 100 z / x, depth x: all points hit one pixel
    calib = VeloCalibration(np.array([[50.0, -100, 0, 0], [50, 0, -100, 0], [1, 0, 0, 0]]), (100, 100))
    pts = np.array([[10.0, 0, 0, 1], [5.0, 0, 0, 1], [20.0, 0, 0, 1], [-3.0, 0, 0, 1]], dtype=np.float32)
    d = project_velodyne(pts, calib)
    assert (d > 0).sum() == 1
    assert d[49, 49] == 5.0  # round(50) - 1 = 49 (devkit's 1-based pixel convention); x < 0 dropped
    np.testing.assert_array_equal(project_velodyne(pts, calib, vel_depth=True), d)


def test_raw_calibration_equals_object_calibration(
    tmp_path: Path, obj_dir: Path, obj_depth: np.ndarray, fake_kitti_raw
) -> None:
    split = fake_kitti_raw(tmp_path, obj_dir)
    calib = raw_calibration(tmp_path / "2011_09_26")
    assert calib.image_size == (1224, 370)
    velo = load_velodyne(obj_dir / "velodyne" / "000000.bin")
    np.testing.assert_allclose(project_velodyne(velo, calib), obj_depth, rtol=1e-6)
    samples = read_split_file(split)
    assert samples[0].cam == 2 and samples[0].frame == 0
    assert kitti_image_path(tmp_path, samples[0]).is_file()
    d = kitti_velodyne_depth(tmp_path, samples[0])  # Eigen-split: velodyne x as depth
    assert d.shape == (370, 1224) and ((d > 0) == (obj_depth > 0)).mean() > 0.999
    assert 0.9 < np.median(d[d > 0] / obj_depth[d > 0]) < 1.1


def test_depth_files(tmp_path: Path, data_dir: Path) -> None:
    d = np.array([[0.0, 1.5], [np.nan, 80.0]], dtype=np.float32)
    np.save(tmp_path / "a.npy", d)
    out = read_depth_file(tmp_path / "a.npy")
    np.testing.assert_array_equal(out, [[0, 1.5], [0, 80]])
    cv2.imwrite(str(tmp_path / "k.png"), np.array([[0, 256 * 10]], dtype=np.uint16))
    np.testing.assert_allclose(read_depth_file(tmp_path / "k.png"), [[0, 10.0]])
    seven = read_depth_file(data_dir / "7scenes" / "frames" / "frame-000000.depth.png", scale=1000.0)
    assert seven.shape == (480, 640) and 0.3 < np.median(seven[seven > 0]) < 5.0
    cv2.imwrite(str(tmp_path / "rgb.png"), np.zeros((4, 4, 3), np.uint8))
    with pytest.raises(DlnetError, match="16-bit"):
        read_depth_file(tmp_path / "rgb.png")
    with pytest.raises(DlnetError, match="unsupported"):
        read_depth_file(tmp_path / "x.exr")


def test_split_files(tmp_path: Path, data_dir: Path) -> None:
    eigen = read_split_file(data_dir / "kitti-splits" / "eigen" / "test_files.txt")
    assert len(eigen) == 697 and eigen[0].name == "2011_09_26/2011_09_26_drive_0002_sync/0000000069_l"
    assert find_split_file("eigen", tmp_path).is_file()
    bad = tmp_path / "bad.txt"
    bad.write_text("2011_09_26/x 12\n")
    with pytest.raises(DlnetError, match="bad.txt:1"):
        read_split_file(bad)
    with pytest.raises(DlnetError, match="not found"):
        find_split_file("nosuchsplit", tmp_path)
