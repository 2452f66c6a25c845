"""KITTI ground truth: Velodyne scans projected through the calibration (object or raw date-folder files) and the
KITTI raw split lists (packaged in ``io/kitti_splits/``). Depth files (16-bit PNG, NPY): see
:mod:`dlnet_cli.io.depthmaps`.

Depth maps are ``(H, W)`` float32 meters, ``0`` = no measurement.

The Velodyne projection reproduces Monodepth2's ``kitti_utils.generate_depth_map`` (itself a port of the KITTI
devkit): keep points in front of the scanner (``x >= 0``), project with ``P_rect @ R_rect_00 @ T_velo_to_cam``,
pixel = ``round(u) - 1`` (the devkit's 1-based MATLAB convention), keep the nearest point per pixel. One difference:
Monodepth2's duplicate search uses a slightly wrong linear index (``row * (W - 1) + col - 1``) that also merges the
last pixel of a row with the first of the next; here each pixel keeps exactly its own nearest point.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dlnet_cli.errors import DlnetError


def read_calib_file(path: str | Path) -> dict[str, np.ndarray]:
    """Parse a KITTI ``key: numbers`` calibration file -> ``{key: float64 array}`` (non-numeric values skipped)."""
    path = Path(path)
    if not path.is_file():
        raise DlnetError(f"calibration file not found: {path}")
    data: dict[str, np.ndarray] = {}
    for line in path.read_text(errors="replace").splitlines():
        if ":" not in line:
            continue
        key, value = line.split(":", 1)
        try:
            data[key.strip()] = np.array([float(v) for v in value.split()], dtype=np.float64)
        except ValueError:
            continue
    return data


def _matrix(calib: dict[str, np.ndarray], key: str, shape: tuple[int, int], path: str | Path) -> np.ndarray:
    if key not in calib or calib[key].size != shape[0] * shape[1]:
        raise DlnetError(f"{path}: missing or malformed {key} (expected {shape[0] * shape[1]} numbers)")
    return calib[key].reshape(shape)


@dataclass(frozen=True)
class VeloCalibration:
    """Projection of Velodyne points to one rectified camera: ``P_velo_to_img`` ``(3, 4)`` = P_rect @ R_rect @
    T_velo_to_cam, and the image size ``(width, height)`` (``None`` when the file does not say)."""

    P_velo_to_img: np.ndarray
    image_size: tuple[int, int] | None


def _homog(m34: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :] = m34
    return out


def raw_calibration(calib_dir: str | Path, cam: int = 2) -> VeloCalibration:
    """KITTI raw-data calibration of a date folder: ``calib_velo_to_cam.txt`` (R, T) and ``calib_cam_to_cam.txt``
    (``R_rect_00``, ``P_rect_0{cam}``, ``S_rect_0{cam}``)."""
    calib_dir = Path(calib_dir)
    c2c_path = calib_dir / "calib_cam_to_cam.txt"
    v2c_path = calib_dir / "calib_velo_to_cam.txt"
    c2c = read_calib_file(c2c_path)
    v2c = read_calib_file(v2c_path)
    velo_to_cam = np.eye(4)
    velo_to_cam[:3, :3] = _matrix(v2c, "R", (3, 3), v2c_path)
    velo_to_cam[:3, 3] = _matrix(v2c, "T", (3, 1), v2c_path)[:, 0]
    r_rect = np.eye(4)
    r_rect[:3, :3] = _matrix(c2c, "R_rect_00", (3, 3), c2c_path)
    p_rect = _matrix(c2c, f"P_rect_0{cam}", (3, 4), c2c_path)
    size = None
    if f"S_rect_0{cam}" in c2c and c2c[f"S_rect_0{cam}"].size == 2:
        w, h = c2c[f"S_rect_0{cam}"]
        size = (int(w), int(h))
    return VeloCalibration(p_rect @ r_rect @ velo_to_cam, size)


def object_calibration(calib_path: str | Path, cam: int = 2) -> VeloCalibration:
    """KITTI object-benchmark calibration ``calib/NNNNNN.txt``: ``Tr_velo_to_cam``, ``R0_rect``, ``P{cam}``."""
    calib = read_calib_file(calib_path)
    velo_to_cam = _homog(_matrix(calib, "Tr_velo_to_cam", (3, 4), calib_path))
    r_rect = np.eye(4)
    r_rect[:3, :3] = _matrix(calib, "R0_rect", (3, 3), calib_path)
    p = _matrix(calib, f"P{cam}", (3, 4), calib_path)
    return VeloCalibration(p @ r_rect @ velo_to_cam, None)


def load_velodyne(path: str | Path) -> np.ndarray:
    """A KITTI ``.bin`` scan -> ``(N, 4)`` float32 (x, y, z, reflectance), Velodyne frame (x forward)."""
    path = Path(path)
    if not path.is_file():
        raise DlnetError(f"Velodyne scan not found: {path}")
    raw = np.fromfile(path, dtype=np.float32)
    if raw.size % 4:
        raise DlnetError(f"{path} is not a KITTI Velodyne scan (float32 x, y, z, reflectance records)")
    return raw.reshape(-1, 4)


def project_velodyne(
    points: np.ndarray, calib: VeloCalibration, image_size: tuple[int, int] | None = None, vel_depth: bool = False
) -> np.ndarray:
    """Project a scan into a sparse depth map (Monodepth2's ``generate_depth_map``).

    Args:
        points: ``(N, >=3)`` Velodyne points (x forward, y left, z up), meters.
        calib: the projection (see :func:`raw_calibration` / :func:`object_calibration`).
        image_size: ``(width, height)``; defaults to ``calib.image_size``.
        vel_depth: store the Velodyne ``x`` (forward distance) instead of the projected camera depth; Monodepth2's
            ``export_gt_depth.py`` uses ``True`` for the Eigen split.

    Returns:
        ``(H, W)`` float32 depth in meters, ``0`` where no point lands; the nearest point wins per pixel.
    """
    size = image_size or calib.image_size
    if size is None:
        raise DlnetError("the image size is needed to project the Velodyne scan (the calibration does not give it)")
    width, height = size
    pts = np.asarray(points, dtype=np.float64)
    pts = pts[pts[:, 0] >= 0]
    homog = np.concatenate([pts[:, :3], np.ones((len(pts), 1))], axis=1)
    im = homog @ calib.P_velo_to_img.T
    z = im[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.round(im[:, 0] / z) - 1
        v = np.round(im[:, 1] / z) - 1
    depth_val = pts[:, 0] if vel_depth else z
    ok = np.isfinite(u) & np.isfinite(v) & (u >= 0) & (v >= 0) & (u < width) & (v < height) & (depth_val > 0)
    u = u[ok].astype(np.int64)
    v = v[ok].astype(np.int64)
    d = depth_val[ok]
    # nearest point per pixel: sort by (pixel, depth) and keep the first entry of each pixel
    lin = v * width + u
    order = np.lexsort((d, lin))
    lin, d = lin[order], d[order]
    first = np.ones(len(lin), dtype=bool)
    first[1:] = lin[1:] != lin[:-1]
    depth = np.zeros(height * width, dtype=np.float32)
    depth[lin[first]] = d[first]
    return depth.reshape(height, width)




# ---------------------------------------------------------------------------------------------------------------------
# KITTI raw splits
# ---------------------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class KittiSample:
    """One split line: ``folder`` (``date/drive_sync``), ``frame`` index, ``side`` (``l``/``r``)."""

    folder: str
    frame: int
    side: str

    @property
    def cam(self) -> int:
        return 2 if self.side == "l" else 3

    @property
    def name(self) -> str:
        return f"{self.folder}/{self.frame:010d}_{self.side}"


def read_split_file(path: str | Path) -> list[KittiSample]:
    """A Monodepth2 split list (``date/drive frame side`` per line) -> samples."""
    path = Path(path)
    if not path.is_file():
        raise DlnetError(f"split file not found: {path}")
    samples = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        parts = line.split()
        if not parts:
            continue
        if len(parts) != 3 or parts[2] not in ("l", "r") or not parts[1].isdigit():
            raise DlnetError(f"{path}:{n}: expected 'date/drive_sync frame l|r', got {line.strip()!r}")
        samples.append(KittiSample(parts[0], int(parts[1]), parts[2]))
    if not samples:
        raise DlnetError(f"split file {path} is empty")
    return samples


def find_split_file(split: str, kitti_root: str | Path) -> Path:
    """Resolve ``--split``: a path to a list file, or a name (``eigen``, ``eigen_zhou``, ``odom``) looked up as
    ``<name>/test_files.txt`` in the split lists shipped with the package (``io/kitti_splits/``, Monodepth2's), then
    in ``<kitti_root>/splits``."""
    p = Path(split)
    if p.is_file():
        return p
    candidates = [
        Path(__file__).resolve().parent / "kitti_splits" / split / "test_files.txt",
        Path(kitti_root) / "splits" / split / "test_files.txt",
    ]
    for c in candidates:
        if c.is_file():
            return c
    raise DlnetError(
        f"split {split!r} not found (looked for {', '.join(str(c) for c in candidates)}); pass a split file path"
    )


def kitti_image_path(kitti_root: str | Path, s: KittiSample) -> Path:
    """The image of a split sample (``image_0{2,3}/data/NNNNNNNNNN.png`` or ``.jpg``)."""
    base = Path(kitti_root) / s.folder / f"image_0{s.cam}" / "data"
    for ext in (".png", ".jpg"):
        p = base / f"{s.frame:010d}{ext}"
        if p.is_file():
            return p
    raise DlnetError(f"KITTI image not found: {base / f'{s.frame:010d}.png'} (or .jpg)")


def kitti_velodyne_depth(
    kitti_root: str | Path, s: KittiSample, image_size: tuple[int, int] | None = None
) -> np.ndarray:
    """Ground truth of a split sample: its Velodyne scan projected with the date folder's raw calibration into the
    sample's camera (2 for ``l``, 3 for ``r``; the Eigen test split is all ``l``), with Monodepth2's
    ``vel_depth=True`` -> ``(H, W)`` float32 meters."""
    date = s.folder.split("/")[0]
    calib = raw_calibration(Path(kitti_root) / date, cam=s.cam)
    velo = load_velodyne(Path(kitti_root) / s.folder / "velodyne_points" / "data" / f"{s.frame:010d}.bin")
    return project_velodyne(velo, calib, image_size, vel_depth=True)
