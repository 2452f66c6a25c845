"""io/trajectories.py: TUM / KITTI files we write are read by evo, readers match evo, malformed files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dlnet_cli.errors import DlnetError
from dlnet_cli.io.trajectories import (
    read_trajectory_kitti,
    read_trajectory_tum,
    write_trajectory_kitti,
    write_trajectory_tum,
)


def _random_poses(n: int, seed: int = 0) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = Rotation.from_rotvec(rng.normal(size=(n, 3))).as_matrix()
    poses[:, :3, 3] = rng.normal(scale=50.0, size=(n, 3))
    return poses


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
