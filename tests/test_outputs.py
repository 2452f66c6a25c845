"""outputs.py: atomic writers, depth images, video, trajectories through evo (PLY: tests/io/test_ply.py)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from dlnet_cli.errors import DlnetError
from dlnet_cli.geometry.quaternion import quaternion_to_rotation, rotation_to_quaternion
from dlnet_cli.io.atomic import atomic_path, write_json
from dlnet_cli.io.depthmaps import colorize_depth, read_depth_png16, write_depth_color_png, write_depth_png16, write_npy
from dlnet_cli.io.images import write_png
from dlnet_cli.io.trajectories import (
    read_trajectory_kitti,
    read_trajectory_tum,
    write_trajectory_kitti,
    write_trajectory_tum,
)
from dlnet_cli.io.video_writer import VideoWriter


def _random_poses(n: int, seed: int = 0) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = Rotation.from_rotvec(rng.normal(size=(n, 3))).as_matrix()
    poses[:, :3, 3] = rng.normal(scale=50.0, size=(n, 3))
    return poses


def _names(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


# ---------------------------------------------------------------------------------------------------------- atomic


def test_atomic_path_replaces_on_success_and_cleans_up_on_error(tmp_path: Path) -> None:
    target = tmp_path / "sub" / "a.png"
    with atomic_path(target) as tmp:
        assert tmp.parent == target.parent and tmp.suffix == ".png" and tmp != target
        tmp.write_bytes(b"one")
    assert target.read_bytes() == b"one"
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_bytes(b"two, half written")
        raise RuntimeError("boom")
    assert target.read_bytes() == b"one"  # old file untouched
    assert _names(target.parent) == ["a.png"]  # no temp file left


def test_failed_write_leaves_no_file(tmp_path: Path) -> None:
    with pytest.raises(ValueError):
        write_png(tmp_path / "x.png", np.zeros((4, 4, 3), np.float32))
    with pytest.raises(ValueError):
        write_trajectory_kitti(tmp_path / "t.txt", np.full((2, 4, 4), np.nan))
    with pytest.raises(TypeError):
        write_json(tmp_path / "r.json", {"bad": object()})
    with pytest.raises(DlnetError, match="nothing was written"), atomic_path(tmp_path / "n.txt"):
        pass
    assert _names(tmp_path) == []


def test_write_into_a_folder_path_is_a_user_error(tmp_path: Path) -> None:
    (tmp_path / "d.npy").mkdir()
    with pytest.raises(DlnetError, match="folder"):
        write_npy(tmp_path / "d.npy", np.zeros(3))


# ---------------------------------------------------------------------------------------------------------- images


def test_png_and_npy_round_trip(tmp_path: Path) -> None:
    import cv2

    rgb = np.random.default_rng(0).integers(0, 256, (5, 7, 3), dtype=np.uint8)
    write_png(tmp_path / "a.png", rgb)
    back = cv2.cvtColor(cv2.imread(str(tmp_path / "a.png")), cv2.COLOR_BGR2RGB)
    np.testing.assert_array_equal(back, rgb)
    depth = np.random.default_rng(1).random((5, 7)).astype(np.float32)
    write_npy(tmp_path / "d.npy", depth)
    loaded = np.load(tmp_path / "d.npy")
    assert loaded.dtype == np.float32
    np.testing.assert_array_equal(loaded, depth)
    assert _names(tmp_path) == ["a.png", "d.npy"]


def test_depth_png16_round_trip(tmp_path: Path) -> None:
    depth = np.array([[0.0, 1.0, 2.5], [np.nan, -3.0, 1000.0], [1e-4, 80.123, np.inf]])
    write_depth_png16(tmp_path / "d.png", depth)
    raw = __import__("cv2").imread(str(tmp_path / "d.png"), -1)
    assert raw.dtype == np.uint16
    np.testing.assert_array_equal(raw, [[0, 256, 640], [0, 0, 65535], [1, round(80.123 * 256), 0]])
    back = read_depth_png16(tmp_path / "d.png")
    assert back.dtype == np.float32
    assert back[0, 1] == 1.0 and back[0, 2] == 2.5 and abs(back[2, 1] - 80.123) <= 1 / 512
    assert back[0, 0] == 0 and back[1, 0] == 0 and back[2, 2] == 0
    write_png(tmp_path / "rgb.png", np.zeros((2, 2, 3), np.uint8))
    with pytest.raises(DlnetError, match="16-bit"):
        read_depth_png16(tmp_path / "rgb.png")
    with pytest.raises(DlnetError, match="does not exist"):
        read_depth_png16(tmp_path / "missing.png")


def test_colorize_depth_near_is_bright_invalid_is_black(tmp_path: Path) -> None:
    depth = np.tile(np.linspace(1.0, 50.0, 64), (8, 1))
    depth[0, 0] = 0.0
    depth[0, 1] = np.nan
    rgb = colorize_depth(depth)
    assert rgb.shape == (8, 64, 3) and rgb.dtype == np.uint8
    np.testing.assert_array_equal(rgb[0, :2], 0)
    brightness = rgb[1].astype(int).sum(axis=1)
    assert brightness[0] > brightness[32] > brightness[-1]  # near = bright
    assert np.all(np.diff(brightness) <= 0)
    np.testing.assert_array_equal(colorize_depth(np.zeros((3, 3))), 0)
    write_depth_color_png(tmp_path / "c.png", depth, vmin=1.0, vmax=50.0)
    assert (tmp_path / "c.png").stat().st_size > 0


# ----------------------------------------------------------------------------------------------------------- video


def test_video_writer_is_atomic(tmp_path: Path) -> None:
    import cv2

    path = tmp_path / "v.mp4"
    with VideoWriter(path, fps=10) as vw:
        for i in range(6):
            vw.write(np.full((48, 64, 3), i * 40, np.uint8))
            assert not path.exists()  # appears only on close
    cap = cv2.VideoCapture(str(path))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 6
    assert (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))) == (64, 48)
    cap.release()
    with pytest.raises(RuntimeError), VideoWriter(tmp_path / "w.mp4", fps=10, size=(64, 48)) as vw:
        vw.write(np.zeros((48, 64, 3), np.uint8))
        raise RuntimeError("interrupted")
    with pytest.raises(ValueError), VideoWriter(tmp_path / "w.mp4", fps=10, size=(64, 48)) as vw:
        vw.write(np.zeros((40, 64, 3), np.uint8))  # wrong size
    with pytest.raises(DlnetError, match="no frames"), VideoWriter(tmp_path / "w.mp4", fps=10):
        pass
    assert _names(tmp_path) == ["v.mp4"]


def test_video_writer_that_cannot_open_is_a_user_error(tmp_path: Path) -> None:
    with pytest.raises(DlnetError, match="cannot open a video writer"):
        VideoWriter(tmp_path / "v.no_such_container", fps=10, size=(64, 48))
    assert _names(tmp_path) == []


# ---------------------------------------------------------------------------------------------------- trajectories


def test_tum_written_by_us_is_read_by_evo(tmp_path: Path) -> None:
    from evo.tools import file_interface

    poses = _random_poses(20)
    stamps = 1305031098.6659 + np.arange(20) * 0.0333
    path = tmp_path / "traj_tum.txt"
    write_trajectory_tum(path, stamps, poses)
    traj = file_interface.read_tum_trajectory_file(str(path))
    np.testing.assert_allclose(traj.timestamps, stamps, rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.asarray(traj.poses_se3), poses, rtol=0, atol=1e-9)
    t2, p2 = read_trajectory_tum(path)
    np.testing.assert_allclose(t2, stamps, rtol=0, atol=1e-9)
    np.testing.assert_allclose(p2, poses, rtol=0, atol=1e-9)


def test_kitti_written_by_us_is_read_by_evo(tmp_path: Path) -> None:
    from evo.tools import file_interface

    poses = _random_poses(20, seed=1)
    path = tmp_path / "traj_kitti.txt"
    write_trajectory_kitti(path, poses)
    traj = file_interface.read_kitti_poses_file(str(path))
    np.testing.assert_allclose(np.asarray(traj.poses_se3), poses, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(read_trajectory_kitti(path), poses)


def test_readers_match_evo_on_shared_trajectories(data_dir: Path) -> None:
    from evo.tools import file_interface

    traj_dir = data_dir / "trajectories"
    kitti = read_trajectory_kitti(traj_dir / "KITTI_00_gt.txt")
    ref = file_interface.read_kitti_poses_file(str(traj_dir / "KITTI_00_gt.txt"))
    assert kitti.shape == (4541, 4, 4)
    np.testing.assert_allclose(kitti, np.asarray(ref.poses_se3), rtol=0, atol=1e-12)
    stamps, tum = read_trajectory_tum(traj_dir / "freiburg1_xyz-groundtruth.txt")
    ref = file_interface.read_tum_trajectory_file(str(traj_dir / "freiburg1_xyz-groundtruth.txt"))
    assert len(stamps) == len(ref.timestamps) == 3000
    np.testing.assert_allclose(stamps, ref.timestamps, rtol=0, atol=1e-9)
    np.testing.assert_allclose(tum, np.asarray(ref.poses_se3), rtol=0, atol=1e-9)


@pytest.mark.parametrize(
    ("reader", "text", "expected"),
    [
        ("kitti", "1 0 0 0 0 1 0 0 0 0 1\n", "line 1: expected 12 numbers"),
        ("kitti", "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 x 0 0 1 0\n", "line 2: 'x' is not a number"),
        ("kitti", "# only a comment\n", "holds no poses"),
        ("tum", "# t x y z qx qy qz qw\n0.0 1 2 3 0 0 0 1\n0.1 1 2 3 0 0 1\n", "line 3: expected 8 numbers"),
        ("tum", "0.0 1 2 3 0 0 0 0\n", "zero quaternion"),
        ("tum", "0.0 1 2 nan 0 0 0 1\n", "line 1: NaN"),
    ],
)
def test_malformed_trajectories_name_file_and_line(tmp_path: Path, reader: str, text: str, expected: str) -> None:
    path = tmp_path / "t.txt"
    path.write_text(text)
    read = read_trajectory_kitti if reader == "kitti" else read_trajectory_tum
    with pytest.raises(DlnetError, match=expected) as info:
        read(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)
    with pytest.raises(DlnetError, match="does not exist"):
        read(tmp_path / "missing.txt")


# ------------------------------------------------------------------------------------------------------------ json


def test_write_json(tmp_path: Path) -> None:
    obj = {"version": "0.1", "scale": np.float32(1.5), "frames": np.int64(3), "K": np.eye(3), "out": tmp_path}
    write_json(tmp_path / "run.json", obj)
    text = (tmp_path / "run.json").read_text()
    assert text.startswith('{\n  "version"') and text.endswith("}\n")
    back = json.loads(text)
    assert back["scale"] == 1.5 and back["frames"] == 3 and back["K"][1] == [0, 1, 0] and back["out"] == str(tmp_path)


def test_quaternion_conversion_matches_scipy_for_every_branch() -> None:
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(3)
    rotvecs = np.concatenate(
        [
            rng.normal(size=(200, 3)),
            np.eye(3) * np.pi,  # 180 degrees about each axis (w = 0)
            np.eye(3) * (np.pi - 1e-9),
            np.zeros((1, 3)),
        ]
    )
    R = Rotation.from_rotvec(rotvecs).as_matrix()
    q = rotation_to_quaternion(R)
    assert np.all(q[:, 3] >= 0)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(quaternion_to_rotation(q), R, atol=1e-12)
    ref = Rotation.from_matrix(R).as_quat()
    ref[ref[:, 3] < 0] *= -1
    same = np.minimum(np.abs(q - ref).max(axis=1), np.abs(q + ref).max(axis=1))  # q and -q when w = 0
    assert same.max() < 1e-9
