"""``dlnet export colmap RUN_DIR OUT_DIR``: a reconstruct run with saved frames as a COLMAP text model
(:func:`export_colmap`), written as a whole folder (temporary folder beside OUT_DIR, then renamed).

``OUT_DIR`` holds ``cameras.txt``, ``images.txt``, ``points3D.txt`` and ``images/NNNNNN.png`` (copies of the saved
frames). Conventions (COLMAP's, not the package's):

* ``cameras.txt``: one ``PINHOLE`` camera ``W H fx fy cx cy`` at the saved frames' resolution. COLMAP puts the
  center of the top-left pixel at (0.5, 0.5), the package at (0, 0): ``cx_colmap = cx + 0.5`` (likewise cy) and
  every 2D observation is shifted by +0.5 too.
* ``images.txt``: per image ``IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME``, the world-to-camera rotation as a
  unit quaternion (w first, ``qw >= 0``) and translation (``x_cam = R x_world + t``), then its ``POINTS2D`` line
  ``X Y POINT3D_ID ...``.
* ``points3D.txt``: ``POINT3D_ID X Y Z R G B ERROR TRACK[] as (IMAGE_ID, POINT2D_IDX)``.

The 3D points are a subsample of back-projected pixels, before any voxel fusion: every ``step``-th pixel (each
axis) of each saved frame's model-resolution depth map that passes the run's filters (``max_depth``, flying
pixels), moved to the world with the frame's pose; colored by its saved frame. Its track: the source frame, where
model pixel ``(u, v)`` is observed at ``((u + 0.5) * sx - 0.5, (v + 0.5) * sy - 0.5)`` of the saved image (+0.5 for
COLMAP), and every saved frame within ``neighbors`` frames that sees it: it projects inside the image, in front,
and that frame's own depth at the nearest model pixel agrees within ``depth_tol`` (relative; occluded or
inconsistent views are left out); the observation there is its projection. World = first camera, the run's units.
Streams over the frames (a window of ``2 * neighbors + 1`` depth maps in memory).
"""

from __future__ import annotations

import shutil
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

import numpy as np

from dlnet_cli.errors import DlnetError
from dlnet_cli.geometry.quaternion import rotation_to_quaternion
from dlnet_cli.geometry.se3_numpy import invert_se3
from dlnet_cli.io.staged import atomic_dir
from dlnet_cli.reconstruct.fusion import valid_depth_mask
from dlnet_cli.reconstruct.saved_frames import SavedRun, load_saved_run


@dataclass
class ColmapOptions:
    """``step`` (model pixels between sampled pixels, each axis), ``neighbors`` (saved frames each side searched for
    observations), ``depth_tol`` (relative depth agreement of an observation)."""

    step: int = 8
    neighbors: int = 5
    depth_tol: float = 0.02


@dataclass
class _Obs:
    """The 2D observations of one image so far: COLMAP x, y (pixels) and 3D point ids."""

    xy: list[np.ndarray] = field(default_factory=list)
    pid: list[np.ndarray] = field(default_factory=list)
    n: int = 0

    def append(self, xy: np.ndarray, pid: np.ndarray) -> np.ndarray:
        """Add observations; returns their POINT2D_IDX."""
        self.xy.append(xy)
        self.pid.append(pid)
        self.n += len(pid)
        return np.arange(self.n - len(pid), self.n)


def check_not_inside(run_dir: Path, out_dir: Path) -> None:
    """DlnetError when replacing ``out_dir`` would delete the run folder itself."""
    run, out = Path(run_dir).resolve(), Path(out_dir).resolve()
    if run == out or out in run.parents:
        raise DlnetError(f"output folder {out_dir} would replace the run folder {run_dir}: choose another one")


def copy_images(run: SavedRun, folder: Path) -> list[str]:
    """Copy the saved frames into ``folder``; their file names."""
    folder.mkdir(parents=True, exist_ok=True)
    names = []
    for i in range(len(run.frames)):
        src = run.image_path(i)
        shutil.copyfile(src, folder / src.name)
        names.append(src.name)
    return names


def _project(K: np.ndarray, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) camera-frame points -> (N, 2) pixels (package convention) and (N,) depth."""
    z = pts[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = np.stack([K[0, 0] * pts[:, 0] / z + K[0, 2], K[1, 1] * pts[:, 1] / z + K[1, 2]], axis=1)
    return uv, z


class _Model:
    """The sampling and track search over a :class:`SavedRun` (see the module docstring)."""

    def __init__(self, run: SavedRun, opts: ColmapOptions):
        self.run, self.opts = run, opts
        self.w2c = invert_se3(run.poses)
        self.cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        w, h = run.depth_size
        self.scale = np.array([run.size[0] / w, run.size[1] / h])

    def depth(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Depth (h, w) and valid mask of saved frame ``i`` (cached; :meth:`evict` drops old ones)."""
        if i not in self.cache:
            d = self.run.depth(i)
            if d.shape != self.run.depth_size[::-1]:
                raise DlnetError(f"{self.run.depth_path(i)} is {d.shape[1]}x{d.shape[0]}, expected "
                                 f"{self.run.depth_size[0]}x{self.run.depth_size[1]}")
            self.cache[i] = (d, valid_depth_mask(d, self.run.max_depth, edge_ratio=self.run.edge_ratio))
        return self.cache[i]

    def evict(self, below: int) -> None:
        for k in [k for k in self.cache if k < below]:
            del self.cache[k]

    def sample(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Frame ``i``'s sampled pixels: world points (N, 3) float64 and their source observations (N, 2) at the
        saved frames' resolution (package convention)."""
        d, mask = self.depth(i)
        s, o = self.opts.step, self.opts.step // 2
        grid = np.zeros_like(mask)
        grid[o::s, o::s] = True
        v, u = np.nonzero(mask & grid)
        z = d[v, u].astype(np.float64)
        K = self.run.K_depth
        cam = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], axis=1)
        P = self.run.poses[i]
        world = cam @ P[:3, :3].T + P[:3, 3]
        obs = (np.stack([u, v], axis=1) + 0.5) * self.scale - 0.5
        return world, obs

    def observe(self, j: int, world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Which world points (N, 3) saved frame ``j`` sees (depth-consistent): (N,) bool and their (M, 2) pixels at
        the saved frames' resolution (package convention)."""
        cam = world @ self.w2c[j, :3, :3].T + self.w2c[j, :3, 3]
        uv_m, z = _project(self.run.K_depth, cam)
        w, h = self.run.depth_size
        ok = (z > 1e-6) & np.all(np.isfinite(uv_m), axis=1)
        iu = np.rint(np.where(ok, uv_m[:, 0], -1)).astype(np.int64)
        iv = np.rint(np.where(ok, uv_m[:, 1], -1)).astype(np.int64)
        ok &= (iu >= 0) & (iu < w) & (iv >= 0) & (iv < h)
        d, mask = self.depth(j)
        iu, iv = np.where(ok, iu, 0), np.where(ok, iv, 0)
        ok &= mask[iv, iu] & (np.abs(d[iv, iu] - z) <= self.opts.depth_tol * z)
        uv, _ = _project(self.run.K, cam[ok])
        W, H = self.run.size
        inside = (uv[:, 0] >= -0.5) & (uv[:, 0] < W - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] < H - 0.5)
        ok[np.flatnonzero(ok)[~inside]] = False
        return ok, uv[inside]


def _colors(img: np.ndarray, obs: np.ndarray) -> np.ndarray:
    """RGB (N, 3) uint8 of the saved image at the nearest pixel of each observation (package convention)."""
    h, w = img.shape[:2]
    iu = np.clip(np.rint(obs[:, 0]).astype(np.int64), 0, w - 1)
    iv = np.clip(np.rint(obs[:, 1]).astype(np.int64), 0, h - 1)
    return img[iv, iu]


def _track_lines(pids: np.ndarray, xyz: np.ndarray, rgb: np.ndarray, tracks: list[tuple[int, np.ndarray,
                 np.ndarray]]) -> Iterator[str]:
    """points3D.txt lines: ``tracks`` lists (image id, point-local rows, POINT2D_IDX) per observing image."""
    per_point: list[list[str]] = [[] for _ in range(len(pids))]
    for image_id, rows, idx in tracks:
        for r, k in zip(rows.tolist(), idx.tolist(), strict=True):
            per_point[r].append(f"{image_id} {k}")
    for p, x, c, tr in zip(pids.tolist(), xyz.tolist(), rgb.tolist(), per_point, strict=True):
        yield f"{p} {x[0]!r} {x[1]!r} {x[2]!r} {c[0]} {c[1]} {c[2]} 0 {' '.join(tr)}\n"


def _image_lines(image_id: int, name: str, c2w: np.ndarray, obs: _Obs) -> str:
    """images.txt's two lines of one image: world-to-camera pose, then its 2D observations."""
    w2c = invert_se3(c2w)
    qx, qy, qz, qw = rotation_to_quaternion(w2c[:3, :3])[0].tolist()
    t = w2c[:3, 3].tolist()
    head = f"{image_id} {qw!r} {qx!r} {qy!r} {qz!r} {t[0]!r} {t[1]!r} {t[2]!r} 1 {name}\n"
    if not obs.n:
        return head + "\n"
    xy = np.concatenate(obs.xy).tolist()
    pid = np.concatenate(obs.pid).tolist()
    return head + " ".join(f"{x!r} {y!r} {p}" for (x, y), p in zip(xy, pid, strict=True)) + "\n"


def _write_model(run: SavedRun, names: list[str], opts: ColmapOptions, images: TextIO, points: TextIO) -> dict:
    """Stream the points and tracks into ``points3D.txt`` and the images into ``images.txt``; counts."""
    model = _Model(run, opts)
    n, nb = len(run.frames), opts.neighbors
    obs = [_Obs() for _ in range(n)]
    next_id, n_obs, written = 1, 0, 0
    for i in range(n):
        world, src_xy = model.sample(i)
        pids = np.arange(next_id, next_id + len(world))
        next_id += len(world)
        rows = np.arange(len(world))
        tracks = [(i + 1, rows, obs[i].append(src_xy + 0.5, pids))]
        for j in range(max(0, i - nb), min(n, i + nb + 1)):
            if j != i:
                seen, xy = model.observe(j, world)
                tracks.append((j + 1, rows[seen], obs[j].append(xy + 0.5, pids[seen])))
        n_obs += sum(len(t[1]) for t in tracks)
        points.writelines(_track_lines(pids, world, _colors(run.image(i), src_xy), tracks))
        while written < n and written < i - nb + 1:  # image `written` gets no more observations
            images.write(_image_lines(written + 1, names[written], run.poses[written], obs[written]))
            obs[written] = _Obs()
            written += 1
        model.evict(i - nb + 1)
    for k in range(written, n):
        images.write(_image_lines(k + 1, names[k], run.poses[k], obs[k]))
    return {"images": n, "points": next_id - 1, "observations": n_obs,
            "mean_track_length": n_obs / max(next_id - 1, 1)}


def export_colmap(run_dir: str | Path, out_dir: str | Path, options: ColmapOptions | None = None,
                  force: bool = False) -> dict:
    """Write the COLMAP text model of a ``--save-frames`` run into ``out_dir`` (see the module docstring).

    Returns the counts (``images``, ``points``, ``observations``, ``mean_track_length``), ``units`` and
    ``warnings``. DlnetError (nothing written) for a folder that is not a run, a run without saved frames, or a
    non-empty ``out_dir`` without ``force``.
    """
    opts = options or ColmapOptions()
    if opts.step < 1 or opts.neighbors < 0 or not opts.depth_tol > 0:
        raise DlnetError("--step must be >= 1, --neighbors >= 0 and --depth-tol positive")
    run = load_saved_run(run_dir)
    check_not_inside(run.path, Path(out_dir))
    (fx, _, cx), (_, fy, cy) = run.K[:2].tolist()
    W, H = run.size
    with atomic_dir(out_dir, force) as tmp:
        names = copy_images(run, tmp / "images")
        (tmp / "cameras.txt").write_text(
            "# Camera list with one line of data per camera:\n#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n"
            f"1 PINHOLE {W} {H} {fx!r} {fy!r} {cx + 0.5!r} {cy + 0.5!r}\n")
        with open(tmp / "images.txt", "w") as images, open(tmp / "points3D.txt", "w") as points:
            images.write("# Image list with two lines of data per image:\n"
                         "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n"
                         "#   POINTS2D[] as (X, Y, POINT3D_ID)\n")
            points.write("# 3D point list with one line of data per point:\n"
                         "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n")
            counts = _write_model(run, names, opts, images, points)
    warnings = [] if run.units == "meters" else ["the run is in relative units (no --gps / --camera-height): so is "
                                                 "the export"]
    return {**counts, "units": run.units, "out": str(out_dir), "warnings": warnings}
