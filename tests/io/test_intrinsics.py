"""camera.py: every intrinsics format, validation errors, exact crop/resize, the field-of-view guess, undistortion."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dlnet_cli.errors import DlnetError
from dlnet_cli.geometry.camera import Intrinsics
from dlnet_cli.io.intrinsics import load_intrinsics, write_intrinsics

KITTI_RAW_CALIB = """calib_time: 09-Jan-2012 13:57:47
corner_dist: 9.950000e-02
S_00: 1.392000e+03 5.120000e+02
K_00: 9.842439e+02 0.000000e+00 6.900000e+02 0.000000e+00 9.808141e+02 2.331966e+02 0.000000e+00 0.000000e+00 1.000000e+00
S_rect_00: 1.242000e+03 3.750000e+02
P_rect_00: 7.215377e+02 0.000000e+00 6.095593e+02 0.000000e+00 0.000000e+00 7.215377e+02 1.728540e+02 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00
S_02: 1.392000e+03 5.120000e+02
S_rect_02: 1.242000e+03 3.750000e+02
R_rect_02: 9.998817e-01 1.511453e-02 -2.841595e-03 -1.511724e-02 9.998853e-01 -9.338510e-04 2.827154e-03 9.766976e-04 9.999955e-01
P_rect_02: 7.215377e+02 0.000000e+00 6.095593e+02 4.485728e+01 0.000000e+00 7.215377e+02 1.728540e+02 2.163791e-01 0.000000e+00 0.000000e+00 1.000000e+00 2.745884e-03
"""  # noqa: E501 - verbatim KITTI lines


def _write(tmp_path: Path, text: str, name: str = "K.txt") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


# --------------------------------------------------------------------------------------------------------- formats


def test_load_3x3_whitespace_comma_and_comments(tmp_path: Path) -> None:
    text = "# my camera\n718.856, 0, 607.1928\n0 718.856 185.2157  # row 2\n\n0,0,1\n"
    intr = load_intrinsics(_write(tmp_path, text))
    assert (intr.fx, intr.fy, intr.cx, intr.cy) == (718.856, 718.856, 607.1928, 185.2157)
    assert intr.size is None and intr.dist is None
    np.testing.assert_array_equal(intr.K, [[718.856, 0, 607.1928], [0, 718.856, 185.2157], [0, 0, 1]])


def test_load_fx_fy_cx_cy_with_dist(tmp_path: Path) -> None:
    intr = load_intrinsics(_write(tmp_path, "500 510 320 240\ndist -0.1 0.01 0.001 -0.002 0.003\n"), (640, 480))
    assert (intr.fx, intr.fy, intr.cx, intr.cy, intr.width, intr.height) == (500, 510, 320, 240, 640, 480)
    assert intr.dist == (-0.1, 0.01, 0.001, -0.002, 0.003)
    assert intr.has_distortion


def test_load_3x3_with_four_dist(tmp_path: Path) -> None:
    intr = load_intrinsics(_write(tmp_path, "500 0 320\n0 500 240\n0 0 1\ndist 0.1 0.2 0.3 0.4\n"))
    assert intr.dist == (0.1, 0.2, 0.3, 0.4)


def test_load_kitti_raw_cam_to_cam(tmp_path: Path) -> None:
    intr = load_intrinsics(_write(tmp_path, KITTI_RAW_CALIB, "calib_cam_to_cam.txt"))
    assert (intr.fx, intr.fy, intr.cx, intr.cy) == (7.215377e02, 7.215377e02, 6.095593e02, 1.728540e02)
    assert intr.size == (1242, 375)
    with pytest.raises(DlnetError, match="1242x375"):
        load_intrinsics(tmp_path / "calib_cam_to_cam.txt", (1280, 720))


def test_load_kitti_object_calib(data_dir: Path) -> None:
    intr = load_intrinsics(data_dir / "kitti-object-lidar" / "calib" / "000000.txt")
    assert (intr.fx, intr.fy, intr.cx, intr.cy) == (707.0493, 707.0493, 604.0814, 180.5066)


def test_load_shared_plain_files(data_dir: Path) -> None:
    kitti = load_intrinsics(data_dir / "kitti-odometry-06" / "K.txt", (1226, 370))
    assert (kitti.fx, kitti.cx, kitti.cy, kitti.size) == (707.0912, 601.8873, 183.1104, (1226, 370))
    scenes = load_intrinsics(data_dir / "7scenes" / "camera-intrinsics.txt")
    assert (scenes.fx, scenes.fy, scenes.cx, scenes.cy) == (585.0, 585.0, 320.0, 240.0)


def test_dist_line_with_colon_is_plain_format(tmp_path: Path) -> None:
    intr = load_intrinsics(_write(tmp_path, "500 500 320 240\ndist: 0.1 0.2 0.3 0.4\n"))
    assert intr.dist == (0.1, 0.2, 0.3, 0.4)


def test_write_then_load_round_trip(tmp_path: Path) -> None:
    intr = Intrinsics(
        1158.7739850178, 1154.0758, 669.6421, 388.08, 1280, 720, (-0.2567, 0.0433, -6.8e-4, 1.2e-4, -0.115)
    )
    write_intrinsics(tmp_path / "out" / "K.txt", intr)
    back = load_intrinsics(tmp_path / "out" / "K.txt", (1280, 720))
    assert back == intr
    assert [p.name for p in (tmp_path / "out").iterdir()] == ["K.txt"]  # no temp files left
    write_intrinsics(tmp_path / "K2.txt", Intrinsics(500, 500, 320, 240))
    assert "dist" not in (tmp_path / "K2.txt").read_text()
    assert load_intrinsics(tmp_path / "K2.txt") == Intrinsics(500, 500, 320, 240)


# ------------------------------------------------------------------------------------------------------ bad files

BAD_FILES = {
    "empty": ("", "is empty"),
    "comments_only": ("# nothing here\n\n", "is empty"),
    "2x3": ("500 0 320\n0 500 240\n", "2 row"),
    "3x4": ("500 0 320 0\n0 500 240 0\n0 0 1 0\n", "3x3 K"),
    "text": ("focal length is about five hundred\n", "not a number"),
    "nan": ("nan 0 320\n0 500 240\n0 0 1\n", "NaN"),
    "inf": ("500 500 inf 240\n", "NaN or infinite"),
    "negative_focal": ("-500 0 320\n0 500 240\n0 0 1\n", "focal lengths must be positive"),
    "zero_focal": ("500 0 240 240\n", "focal lengths must be positive"),
    "last_row": ("500 0 320\n0 500 240\n0 0 2\n", "last row"),
    "bad_dist": ("500 500 320 240\ndist 0.1 0.2\n", "dist"),
    "dist_not_last": ("dist 0.1 0.2 0.3 0.4\n500 500 320 240\n", "must come last"),
    "kitti_without_p2": ("P0: 1 0 0 0 0 1 0 0 0 0 1 0\n", "P_rect_02"),
    "kitti_short_p2": ("P2: 7 0 6 0 0 7 1 0 0 0 1\n", "12 numbers"),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_bad_intrinsics_raise_one_line_dlnet_error(tmp_path: Path, case: str) -> None:
    text, expected = BAD_FILES[case]
    path = _write(tmp_path, text)
    with pytest.raises(DlnetError, match=expected) as info:
        load_intrinsics(path)
    message = str(info.value)
    assert "\n" not in message and str(path) in message


def test_missing_and_binary_files(tmp_path: Path) -> None:
    with pytest.raises(DlnetError, match="does not exist"):
        load_intrinsics(tmp_path / "nope.txt")
    with pytest.raises(DlnetError, match="not a file"):
        load_intrinsics(tmp_path)
    (tmp_path / "bin.txt").write_bytes(b"\xff\xfe\x00\x81\x82")
    with pytest.raises(DlnetError, match="not a text file"):
        load_intrinsics(tmp_path / "bin.txt")


def test_principal_point_outside_image(tmp_path: Path) -> None:
    path = _write(tmp_path, "500 500 700 240\n")
    assert load_intrinsics(path).cx == 700  # size unknown: accepted
    with pytest.raises(DlnetError, match="outside the 640x480 image"):
        load_intrinsics(path, (640, 480))
    with pytest.raises(DlnetError, match="outside"):
        Intrinsics(500, 500, 320, 240).with_size(320, 200)
    assert Intrinsics(500, 500, 320, 240).with_size(640, 480).size == (640, 480)


def test_skew_is_ignored_with_a_warning(tmp_path: Path) -> None:
    with pytest.warns(UserWarning, match="skew"):
        intr = load_intrinsics(_write(tmp_path, "500 0.5 320\n0 500 240\n0 0 1\n"))
    assert intr.K[0, 1] == 0.0


# --------------------------------------------------------------------------------------------------- crop / resize








# --------------------------------------------------------------------------------------------------------- fov guess




# ---------------------------------------------------------------------------------------------------- undistortion




