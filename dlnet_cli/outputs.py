"""Atomic writers for every output (PNG, 16-bit depth PNG, NPY, MP4, PLY, trajectories, JSON) and their readers.

Every writer first writes a temporary file in the destination folder, with the same suffix (so OpenCV / Open3D pick
the format from the name), then moves it over the destination with ``os.replace``: a reader never sees a half-written
file, and a failed write leaves nothing behind. Parent folders are created as needed.

File formats (see ``ARCHITECTURE.md``):

* depth color PNG: magma colormap of inverse depth (near = bright), invalid (0 / non-finite) = black;
* 16-bit depth PNG: ``uint16(depth * 256)``, 0 = invalid (KITTI convention);
* PLY: binary little-endian, ``float x y z`` + ``uchar red green blue`` (Open3D);
* TUM trajectory: ``timestamp tx ty tz qx qy qz qw`` per line; KITTI: the 3x4 ``[R|t]`` row-major, 12 numbers per
  line. Poses are camera-to-world 4x4 matrices.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from dlnet_cli.errors import DlnetError
from dlnet_cli.userfiles import read_text

__all__ = [
    "VideoWriter",
    "atomic_path",
    "colorize_depth",
    "read_depth_png16",
    "read_ply",
    "read_trajectory_kitti",
    "read_trajectory_tum",
    "write_depth_color_png",
    "write_depth_png16",
    "write_json",
    "write_npy",
    "write_ply",
    "write_png",
    "write_text",
    "write_trajectory_kitti",
    "write_trajectory_tum",
]

_SPLIT_RE = re.compile(r"[,\s]+")


# --------------------------------------------------------------------------------------------------------- atomic


def _temp_path(path: Path) -> Path:
    return path.with_name(f".{path.stem}.tmp-{uuid.uuid4().hex[:12]}{path.suffix}")


def _discard(tmp: Path) -> None:
    try:
        tmp.unlink()
    except FileNotFoundError:
        pass
    except OSError:  # pragma: no cover - best effort cleanup
        pass


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path`` (same suffix); on success move it onto ``path``, on error delete it.

    The body must create the file at the yielded path. ``OSError`` (permission denied, disk full, ...) becomes a
    one-line :class:`DlnetError` naming ``path``.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise DlnetError(f"cannot create folder {path.parent}: {exc.strerror or exc}") from None
    if path.is_dir():
        raise DlnetError(f"cannot write {path}: it is a folder")
    tmp = _temp_path(path)
    try:
        yield tmp
        if not tmp.exists():
            raise DlnetError(f"cannot write {path}: nothing was written")
        os.replace(tmp, path)
    except OSError as exc:
        _discard(tmp)
        raise DlnetError(f"cannot write {path}: {exc.strerror or exc}") from None
    except BaseException:
        _discard(tmp)
        raise


def write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def write_text(path: str | Path, text: str) -> None:
    """Write UTF-8 ``text`` to ``path`` atomically."""
    write_bytes(path, text.encode("utf-8"))


# ---------------------------------------------------------------------------------------------------------- images


def _encode_image(path: Path, img: np.ndarray) -> bytes:
    import cv2

    ext = path.suffix.lower() or ".png"
    ok, buf = cv2.imencode(ext, img)
    if not ok:
        raise DlnetError(f"cannot encode an image as {ext} for {path}")
    return buf.tobytes()


def write_png(path: str | Path, rgb: np.ndarray) -> None:
    """Write an image: RGB ``(H, W, 3)``, RGBA ``(H, W, 4)`` or gray ``(H, W)``, uint8 or uint16.

    The format follows the suffix (``.png`` lossless; ``.jpg`` also works).
    """
    import cv2

    path = Path(path)
    img = np.asarray(rgb)
    if img.dtype not in (np.uint8, np.uint16):
        raise ValueError(f"write_png expects uint8 or uint16, got {img.dtype}")
    if img.ndim == 3 and img.shape[2] == 3:
        img = cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2BGR)
    elif img.ndim == 3 and img.shape[2] == 4:
        img = cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGBA2BGRA)
    elif img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    elif img.ndim != 2:
        raise ValueError(f"write_png expects (H,W), (H,W,3) or (H,W,4), got {img.shape}")
    write_bytes(path, _encode_image(path, np.ascontiguousarray(img)))


_MAGMA_LUT: np.ndarray | None = None


def _magma_lut() -> np.ndarray:
    """(256, 3) uint8 RGB magma colormap."""
    global _MAGMA_LUT
    if _MAGMA_LUT is None:
        import cv2

        bgr = cv2.applyColorMap(np.arange(256, dtype=np.uint8).reshape(256, 1), cv2.COLORMAP_MAGMA)
        _MAGMA_LUT = np.ascontiguousarray(bgr[:, 0, ::-1])
    return _MAGMA_LUT


def colorize_depth(
    depth: np.ndarray, vmin: float | None = None, vmax: float | None = None, percentile: float = 95.0
) -> np.ndarray:
    """Magma-colored depth, near = bright.

    Colors inverse depth. The bright end is ``1 / vmin`` (default: the ``percentile``-th percentile of the valid
    inverse depths, robust to a few very near pixels), the dark end ``1 / vmax`` (default: the smallest valid inverse
    depth). Invalid pixels (0, negative, non-finite) are black.

    Args:
        depth: (H, W) depth, any unit.
    Returns:
        (H, W, 3) uint8 RGB.
    """
    d, valid = _depth_map(depth, "colorize_depth expects (H, W)")
    out = np.zeros((*d.shape, 3), dtype=np.uint8)
    if not valid.any():
        return out
    inv = 1.0 / d[valid]
    hi = 1.0 / vmin if vmin is not None and vmin > 0 else float(np.percentile(inv, percentile))
    lo = 1.0 / vmax if vmax is not None and vmax > 0 else float(inv.min())
    if not hi > lo:
        hi = lo + max(abs(lo) * 1e-6, 1e-12)
    t = np.clip((inv - lo) / (hi - lo), 0.0, 1.0)
    out[valid] = _magma_lut()[np.round(t * 255.0).astype(np.intp)]
    return out


def _depth_map(depth: np.ndarray, message: str) -> tuple[np.ndarray, np.ndarray]:
    """(H, W) or (1, H, W) depth -> (float64 (H, W) depth, valid mask: finite and > 0); ValueError otherwise."""
    d = np.asarray(depth, dtype=np.float64)
    if d.ndim == 3 and d.shape[0] == 1:
        d = d[0]
    if d.ndim != 2:
        raise ValueError(f"{message}, got {d.shape}")
    return d, np.isfinite(d) & (d > 0)


def write_depth_color_png(
    path: str | Path, depth: np.ndarray, vmin: float | None = None, vmax: float | None = None
) -> None:
    """Write ``colorize_depth(depth, vmin, vmax)`` as a PNG (depth (H, W))."""
    write_png(path, colorize_depth(depth, vmin=vmin, vmax=vmax))


def depth_to_png16(depth: np.ndarray, scale: float = 256.0) -> np.ndarray:
    """(H, W) depth in meters -> uint16 ``round(depth * scale)``; invalid -> 0; valid clipped to [1, 65535]."""
    d, valid = _depth_map(depth, "depth must be (H, W)")
    out = np.zeros(d.shape, dtype=np.uint16)
    out[valid] = np.clip(np.round(d[valid] * scale), 1, 65535).astype(np.uint16)
    return out


def write_depth_png16(path: str | Path, depth: np.ndarray) -> None:
    """Write (H, W) depth in meters as a 16-bit PNG: ``depth * 256``, 0 = invalid, clipped at 65535 (255.996 m)."""
    path = Path(path)
    write_bytes(path, _encode_image(path.with_suffix(".png"), depth_to_png16(depth)))


def read_depth_png16(path: str | Path, scale: float = 256.0) -> np.ndarray:
    """Read a 16-bit depth PNG -> (H, W) float32 ``value / scale`` (0 stays 0 = invalid)."""
    import cv2

    path = Path(path)
    if not path.is_file():
        raise DlnetError(f"depth file {path} does not exist")
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DlnetError(f"depth file {path} is not a readable image")
    if img.dtype != np.uint16 or img.ndim != 2:
        raise DlnetError(f"depth file {path} is not a 16-bit single-channel PNG ({img.dtype}, shape {img.shape})")
    return (img.astype(np.float32) / np.float32(scale)).astype(np.float32)


def write_npy(path: str | Path, array: np.ndarray) -> None:
    """Write an array as ``.npy`` (dtype kept; depth maps are float32 meters)."""
    arr = np.asarray(array)
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.save(f, arr, allow_pickle=False)


# ----------------------------------------------------------------------------------------------------------- video


class VideoWriter:
    """Atomic MP4 (``mp4v``) writer: frames go to a temporary file that replaces ``path`` on :meth:`close`.

    Usage::

        with VideoWriter("out.mp4", fps=10) as vw:
            vw.write(rgb)  # (H, W, 3) uint8 RGB; the size comes from ``size`` or the first frame

    Leaving the ``with`` block through an exception discards the partial file. Closing with no frames written
    raises :class:`DlnetError`.
    """

    def __init__(self, path: str | Path, fps: float, size: tuple[int, int] | None = None) -> None:
        if not (fps > 0 and np.isfinite(fps)):
            raise DlnetError(f"video frame rate must be positive, got {fps}")
        self.path = Path(path)
        self.fps = float(fps)
        self.size = (int(size[0]), int(size[1])) if size is not None else None
        self.frames = 0
        self._writer = None
        self._tmp: Path | None = None
        self._closed = False
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise DlnetError(f"cannot create folder {self.path.parent}: {exc.strerror or exc}") from None
        if self.size is not None:
            self._open()

    def _open(self) -> None:
        import cv2

        self._tmp = _temp_path(self.path)
        writer = cv2.VideoWriter(str(self._tmp), cv2.VideoWriter_fourcc(*"mp4v"), self.fps, self.size)
        if not writer.isOpened():
            writer.release()
            _discard(self._tmp)
            raise DlnetError(f"OpenCV cannot open a video writer for {self.path} (mp4v, {self.size[0]}x{self.size[1]})")
        self._writer = writer

    def write(self, rgb: np.ndarray) -> None:
        """Append one (H, W, 3) uint8 RGB frame."""
        import cv2

        if self._closed:
            raise ValueError("VideoWriter is closed")
        frame = np.asarray(rgb)
        if frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[2] != 3:
            raise ValueError(f"video frames must be (H, W, 3) uint8, got {frame.shape} {frame.dtype}")
        if self.size is None:
            self.size = (frame.shape[1], frame.shape[0])
            self._open()
        if (frame.shape[1], frame.shape[0]) != self.size:
            raise ValueError(f"frame is {frame.shape[1]}x{frame.shape[0]}, the video is {self.size[0]}x{self.size[1]}")
        self._writer.write(cv2.cvtColor(np.ascontiguousarray(frame), cv2.COLOR_RGB2BGR))
        self.frames += 1

    def abort(self) -> None:
        """Discard everything written so far (``path`` is left untouched)."""
        if self._writer is not None:
            self._writer.release()
            self._writer = None
        if self._tmp is not None:
            _discard(self._tmp)
        self._closed = True

    def close(self) -> None:
        """Finish the file and move it onto ``path``."""
        if self._closed:
            return
        if self.frames == 0:
            self.abort()
            raise DlnetError(f"no frames were written to {self.path}")
        self._writer.release()
        self._writer = None
        self._closed = True
        try:
            os.replace(self._tmp, self.path)
        except OSError as exc:
            _discard(self._tmp)
            raise DlnetError(f"cannot write {self.path}: {exc.strerror or exc}") from None

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            self.abort()
        else:
            self.close()

    def __del__(self) -> None:  # an unclosed writer leaves no temp file behind
        try:
            if not self._closed:
                self.abort()
        except Exception:
            pass


# ----------------------------------------------------------------------------------------------------- point cloud


def write_ply(path: str | Path, points: np.ndarray, colors: np.ndarray | None = None) -> None:
    """Write a binary little-endian PLY (``float x y z``, ``uchar red green blue``) with Open3D.

    Args:
        points: (N, 3) float, meters (stored as float32).
        colors: (N, 3) uint8 RGB, or None.
    """
    pts = np.asarray(points, dtype=np.float32)
    if pts.size == 0:
        pts = np.zeros((0, 3), np.float32)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got {pts.shape}")
    cols = None
    if colors is not None:
        cols = np.asarray(colors)
        if cols.dtype != np.uint8:
            raise ValueError(f"colors must be uint8, got {cols.dtype}")
        cols = cols.reshape(-1, 3)
        if len(cols) != len(pts):
            raise ValueError(f"{len(pts)} points but {len(cols)} colors")
    if len(pts) == 0:  # Open3D refuses to write an empty cloud: write the (valid) header ourselves
        props = "property float x\nproperty float y\nproperty float z\n"
        if cols is not None:
            props += "property uchar red\nproperty uchar green\nproperty uchar blue\n"
        header = f"ply\nformat binary_little_endian 1.0\nelement vertex 0\n{props}end_header\n"
        write_bytes(path, header.encode("ascii"))
        return
    import open3d as o3d

    pcd = o3d.t.geometry.PointCloud()
    pcd.point.positions = o3d.core.Tensor(np.ascontiguousarray(pts))
    if cols is not None:
        pcd.point.colors = o3d.core.Tensor(np.ascontiguousarray(cols))
    with atomic_path(path) as tmp:
        if not o3d.t.io.write_point_cloud(str(tmp), pcd, write_ascii=False, compressed=False):
            raise DlnetError(f"Open3D could not write {path}")


def read_ply(path: str | Path) -> tuple[np.ndarray, np.ndarray | None]:
    """Read a PLY point cloud -> points (N, 3) float32, colors (N, 3) uint8 or None."""
    path = Path(path)
    if not path.is_file():
        raise DlnetError(f"point cloud {path} does not exist")
    with open(path, "rb") as f:
        head = f.read(512)
    if not head.startswith(b"ply"):
        raise DlnetError(f"point cloud {path} is not a PLY file")
    if re.search(rb"element vertex 0\s", head):
        has_color = b"property uchar red" in head
        return np.zeros((0, 3), np.float32), (np.zeros((0, 3), np.uint8) if has_color else None)
    import open3d as o3d

    pcd = o3d.t.io.read_point_cloud(str(path))
    if "positions" not in pcd.point:
        raise DlnetError(f"point cloud {path} could not be read (malformed PLY)")
    pts = pcd.point.positions.numpy().astype(np.float32)
    cols = None
    if "colors" in pcd.point:
        c = pcd.point.colors.numpy()
        if c.dtype != np.uint8:
            c = np.clip(np.round(c.astype(np.float64) * 255.0), 0, 255).astype(np.uint8)
        cols = c
    return pts, cols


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


def rotation_to_quaternion(R: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations -> (N, 4) unit quaternions ``qx qy qz qw`` with ``qw >= 0``.

    The matrices are first projected onto the nearest rotation (SVD), then converted with Shepperd's method
    (numerically stable for every angle). numpy only.
    """
    R = np.asarray(R, dtype=np.float64).reshape(-1, 3, 3)
    U, _, Vt = np.linalg.svd(R)
    D = np.ones((len(R), 3))
    D[:, 2] = np.sign(np.linalg.det(U @ Vt))
    R = (U * D[:, None, :]) @ Vt
    q = np.empty((len(R), 4))
    tr = np.trace(R, axis1=1, axis2=2)
    diag = np.stack([R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]], axis=1)
    case = np.where(tr > diag.max(axis=1), 3, diag.argmax(axis=1))  # 3: w is the largest component
    for k in range(4):
        m = case == k
        if not m.any():
            continue
        r = R[m]
        if k == 3:
            s = 2.0 * np.sqrt(1.0 + tr[m])
            q[m] = np.stack(
                [(r[:, 2, 1] - r[:, 1, 2]) / s, (r[:, 0, 2] - r[:, 2, 0]) / s, (r[:, 1, 0] - r[:, 0, 1]) / s, s / 4],
                axis=1,
            )
        else:
            i, j, n = k, (k + 1) % 3, (k + 2) % 3
            s = 2.0 * np.sqrt(1.0 + r[:, i, i] - r[:, j, j] - r[:, n, n])
            qk = np.empty((len(r), 4))
            qk[:, i] = s / 4
            qk[:, j] = (r[:, j, i] + r[:, i, j]) / s
            qk[:, n] = (r[:, n, i] + r[:, i, n]) / s
            qk[:, 3] = (r[:, n, j] - r[:, j, n]) / s
            q[m] = qk
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 3] < 0] *= -1.0
    return q


def quaternion_to_rotation(q: np.ndarray) -> np.ndarray:
    """(N, 4) quaternions ``qx qy qz qw`` (normalised here) -> (N, 3, 3) rotations. numpy only."""
    q = np.asarray(q, dtype=np.float64).reshape(-1, 4)
    x, y, z, w = (q / np.linalg.norm(q, axis=1, keepdims=True)).T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], axis=1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], axis=1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], axis=1),
        ],
        axis=1,
    )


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


def _json_default(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return dataclasses.asdict(obj)
    if isinstance(obj, set | frozenset | tuple):
        return list(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")


def write_json(path: str | Path, obj) -> None:
    """Write ``obj`` as JSON (indent 2, trailing newline); numpy values, paths and dataclasses are converted."""
    write_text(path, json.dumps(obj, indent=2, default=_json_default) + "\n")
