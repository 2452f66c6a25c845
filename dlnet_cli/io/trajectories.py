"""Trajectory files: TUM (``timestamp tx ty tz qx qy qz qw`` per line) and KITTI (the 3x4 ``[R|t]`` row-major, 12
numbers per line), camera-to-world poses as 4x4 matrices; writers (atomic), readers with one-line errors, format
detection, and the ``--gt-poses`` loader. evo reads both formats."""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from dlnet_cli.errors import DlnetError
from dlnet_cli.geometry.quaternion import quaternion_to_rotation, rotation_to_quaternion
from dlnet_cli.io.atomic import write_text
from dlnet_cli.io.userfiles import read_text

_SPLIT_RE = re.compile(r"[,\s]+")
TrajFormat = Literal["auto", "tum", "kitti"]


# --------------------------------------------------------------------------------------------------------- atomic












# ---------------------------------------------------------------------------------------------------------- images
























# ----------------------------------------------------------------------------------------------------------- video




# ----------------------------------------------------------------------------------------------------- point cloud






# ---------------------------------------------------------------------------------------------------- trajectories


def _check_poses(poses: np.ndarray) -> np.ndarray:
    P = np.asarray(poses, dtype=np.float64)
    if P.ndim != 3 or P.shape[1:] not in ((4, 4), (3, 4)):
        raise ValueError(f"poses must be (N, 4, 4), got {P.shape}")
    if not np.all(np.isfinite(P)):
        raise ValueError("poses contain NaN or infinite values")
    return P


def _fmt(v: float) -> str:
    return repr(float(v))  # shortest string that round-trips exactly






def format_trajectory_tum(timestamps: np.ndarray, poses: np.ndarray) -> str:
    P = _check_poses(poses)
    t = np.asarray(timestamps, dtype=np.float64).reshape(-1)
    if len(t) != len(P):
        raise ValueError(f"{len(t)} timestamps but {len(P)} poses")
    q = rotation_to_quaternion(P[:, :3, :3]) if len(P) else np.zeros((0, 4))
    lines = ["# timestamp tx ty tz qx qy qz qw"]
    for i in range(len(P)):
        vals = [t[i], *P[i, :3, 3], *q[i]]
        lines.append(" ".join(_fmt(v) for v in vals))
    return "\n".join(lines) + "\n"


def write_trajectory_tum(path: str | Path, timestamps: np.ndarray, poses: np.ndarray) -> None:
    """Write a TUM trajectory: one line ``timestamp tx ty tz qx qy qz qw`` per pose (timestamps (N,) seconds,
    poses (N, 4, 4) camera-to-world), after a ``#`` header line."""
    write_text(path, format_trajectory_tum(timestamps, poses))


def write_trajectory_kitti(path: str | Path, poses: np.ndarray) -> None:
    """Write a KITTI trajectory: the 3x4 ``[R|t]`` of each (4, 4) pose, row-major, 12 numbers per line."""
    P = _check_poses(poses)
    lines = [" ".join(_fmt(v) for v in p[:3, :4].reshape(-1)) for p in P]
    write_text(path, "".join(line + "\n" for line in lines))


def trajectory_format(path: str | Path) -> str:
    """``"tum"`` (8 numbers per line) or ``"kitti"`` (12), from the first data line of a trajectory file."""
    path = Path(path)
    for line in read_text(path, "trajectory file").splitlines():
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        n = len(s.replace(",", " ").split())
        if n == 8:
            return "tum"
        if n == 12:
            return "kitti"
        raise DlnetError(
            f"trajectory file {path}: {n} values per line; expected TUM (8: timestamp tx ty tz qx qy qz qw) "
            f"or KITTI (12: row-major 3x4)"
        )
    raise DlnetError(f"trajectory file {path} holds no poses")


def _read_rows(path: Path, columns: int, what: str) -> np.ndarray:
    text = read_text(path, "trajectory file")
    rows = []
    for line_no, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        tokens = [tok for tok in _SPLIT_RE.split(line) if tok]
        if len(tokens) != columns:
            raise DlnetError(
                f"trajectory file {path}: line {line_no}: expected {columns} numbers ({what}), found {len(tokens)}"
            )
        try:
            values = [float(tok) for tok in tokens]
        except ValueError:
            bad = next(tok for tok in tokens if not _is_float(tok))
            raise DlnetError(f"trajectory file {path}: line {line_no}: {bad!r} is not a number") from None
        if not all(np.isfinite(values)):
            raise DlnetError(f"trajectory file {path}: line {line_no}: NaN or infinite value")
        rows.append(values)
    if not rows:
        raise DlnetError(f"trajectory file {path} holds no poses")
    return np.asarray(rows, dtype=np.float64)


def _is_float(tok: str) -> bool:
    try:
        float(tok)
    except ValueError:
        return False
    return True


def read_trajectory_tum(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a TUM trajectory -> timestamps (N,) float64, poses (N, 4, 4) float64 (``#`` lines skipped)."""
    path = Path(path)
    rows = _read_rows(path, 8, "timestamp tx ty tz qx qy qz qw")
    norms = np.linalg.norm(rows[:, 4:8], axis=1)
    if np.any(norms < 1e-12):
        line = int(np.argmax(norms < 1e-12))
        raise DlnetError(f"trajectory file {path}: pose {line + 1} has a zero quaternion")
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    poses[:, :3, :3] = quaternion_to_rotation(rows[:, 4:8])
    poses[:, :3, 3] = rows[:, 1:4]
    return rows[:, 0].copy(), poses


def read_trajectory_kitti(path: str | Path) -> np.ndarray:
    """Read a KITTI trajectory (12 numbers per line, row-major 3x4) -> poses (N, 4, 4) float64."""
    rows = _read_rows(Path(path), 12, "row-major 3x4 pose")
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    poses[:, :3, :4] = rows.reshape(-1, 3, 4)
    return poses


# ------------------------------------------------------------------------------------------------------------ json


@dataclass
class Trajectory:
    """``poses`` (N, 4, 4) camera-to-world; ``stamps`` (N,) seconds, or ``None`` (KITTI format)."""

    poses: np.ndarray
    stamps: np.ndarray | None
    path: Path


def load_trajectory(path: str | Path, fmt: TrajFormat = "auto") -> Trajectory:
    """Read a TUM or KITTI trajectory (``auto``: by the number of columns)."""
    path = Path(path)
    kind = trajectory_format(path) if fmt == "auto" else fmt
    if kind == "tum":
        stamps, poses = read_trajectory_tum(path)
        return Trajectory(poses, stamps, path)
    if kind == "kitti":
        return Trajectory(read_trajectory_kitti(path), None, path)
    raise DlnetError(f"unknown trajectory format {fmt!r} (choose tum or kitti)")


def load_gt_poses(path: str | Path) -> tuple[np.ndarray, np.ndarray | None]:
    """``--gt-poses``: a TUM file (8 columns; matched by timestamps) or KITTI file (12 columns; one pose per input
    frame) -> (poses (N, 4, 4), timestamps or None)."""
    from dlnet_cli.io.trajectories import read_trajectory_kitti, read_trajectory_tum, trajectory_format

    if trajectory_format(path) == "tum":
        t, P = read_trajectory_tum(path)
        return P, t
    return read_trajectory_kitti(path), None
