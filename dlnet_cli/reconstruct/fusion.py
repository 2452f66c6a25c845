"""Depth filtering and streaming voxel fusion of colored points; optional TSDF mesh.

* :func:`valid_depth_mask`: keeps pixels with ``min_depth < depth <= max_depth`` (sky and far noise go; the depth
  network's sky is far), treats pixels at ``depth >= far_depth`` as no depth at all (the network's *sky*: predicted
  at or near its maximum depth, :data:`SKY_DEPTH_FRACTION` of the model's ``max_depth`` in its own units; ``dlnet
  reconstruct`` passes that times the frame's scale, :func:`sky_depth`, so sky never becomes a wall in the cloud,
  whatever the metric scale and ``--max-depth``; their neighbours sit next to a hole and go too), drops
  ``top_rows`` (fraction of the image height, default 0) and *flying pixels*: a pixel whose 3x3 neighbourhood spans
  a depth ratio ``max / min > 1 + edge_ratio`` (default 0.25) sits on a depth edge, where back-projection smears
  points between foreground and background. (A flat road seen at a grazing angle keeps a 3x3 ratio below 1.25 until
  ~8 rows below the horizon, i.e. beyond the usual ``--max-depth``.)
* back-projection of the kept pixels is :func:`dlnet_cli.geometry.projection.backproject_np` (pixel centres at
  integer coordinates).
* :class:`VoxelFusion`: streaming fusion on a fixed world grid (voxel size ``voxel``, anchored at the origin, so the
  grid never shifts between updates). Each voxel keeps the *sum* of its points' positions and colors and their
  count; the output point is the mean. Points are pre-aggregated per frame, then merged into cubic tiles of the
  grid (each a small sorted array: merging never copies the whole map). Memory stays bounded on long drives: tiles
  farther than ``keep_radius`` from the current camera (``dlnet reconstruct`` uses the farthest distance a point
  within max depth can have, along the image corner's ray, + 2 m + 4 voxels: nothing new lands there unless the
  car comes back) are finalized and spilled to an unlinked temporary file; :meth:`VoxelFusion.write_ply` streams
  the spilled and in-memory voxels into one PLY (:func:`dlnet_cli.io.ply.ply_writer`). (A drive that revisits a
  place after leaving it gets a second, unmerged layer of voxels there.)
* :class:`TsdfMesher`: Open3D ``ScalableTSDFVolume`` integration (``--mesh``) -> triangle mesh PLY. Its memory
  grows with the mapped area (unlike the point fusion).
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from dlnet_cli.errors import DlnetError
from dlnet_cli.io.atomic import atomic_path
from dlnet_cli.io.ply import VERTEX_DTYPE, ply_writer, vertex_records

#: predicted depth >= this fraction of the model's max_depth (relative units, before metric scaling) is sky
SKY_DEPTH_FRACTION = 0.9

_BITS = 21
_OFF = 1 << (_BITS - 1)
_MASK = (1 << _BITS) - 1


def valid_depth_mask(
    depth: np.ndarray,
    max_depth: float,
    min_depth: float = 1e-3,
    edge_ratio: float = 0.25,
    top_rows: float = 0.0,
    far_depth: float | None = None,
) -> np.ndarray:
    """Pixels of ``depth`` (h, w) worth turning into points: (h, w) bool (see the module docstring).

    far_depth: depth (same units as ``depth``) at and beyond which a pixel is sky, i.e. no depth (None: none is).
    """
    d = np.asarray(depth, dtype=np.float32)
    if far_depth is not None:
        d = np.where(d >= np.float32(far_depth), np.float32(0.0), d)
    valid = np.isfinite(d) & (d > min_depth) & (d <= max_depth)
    if edge_ratio is not None and edge_ratio > 0:
        pos = np.isfinite(d) & (d > 0)
        kernel = np.ones((3, 3), np.uint8)
        dmax = cv2.dilate(np.where(pos, d, np.float32(0.0)), kernel, borderType=cv2.BORDER_REPLICATE)
        dmin = cv2.erode(np.where(pos, d, np.float32(np.inf)), kernel, borderType=cv2.BORDER_REPLICATE)
        with np.errstate(divide="ignore", invalid="ignore"):
            valid &= dmax <= dmin * np.float32(1.0 + edge_ratio)
        # next to a hole (no depth, e.g. sky = 0): an edge too
        valid &= cv2.erode(pos.astype(np.uint8), kernel, borderType=cv2.BORDER_REPLICATE).astype(bool)
    if top_rows > 0:
        valid[: int(round(top_rows * d.shape[0]))] = False
    return valid


def sky_depth(model_max_depth: float | None, scale: float = 1.0, fraction: float = SKY_DEPTH_FRACTION) -> float | None:
    """The ``far_depth`` of :func:`valid_depth_mask` for a frame whose depth is the model's times ``scale``:
    ``fraction * model_max_depth * scale`` (None when the model's max depth is unknown or ``fraction`` is 0)."""
    if model_max_depth is None or not fraction > 0:
        return None
    return float(fraction) * float(model_max_depth) * float(scale)


def _pack(ijk: np.ndarray) -> np.ndarray:
    k = (ijk + _OFF).astype(np.int64)
    return (k[:, 0] << (2 * _BITS)) | (k[:, 1] << _BITS) | k[:, 2]


def _unpack(keys: np.ndarray) -> np.ndarray:
    """Packed voxel keys (M,) -> integer voxel coordinates (M, 3)."""
    return np.stack([(keys >> (2 * _BITS)) & _MASK, (keys >> _BITS) & _MASK, keys & _MASK], axis=1) - _OFF


def _aggregate(keys: np.ndarray, values: np.ndarray, counts: np.ndarray | None = None):
    """Sum ``values`` (N, C) and ``counts`` (N,) per unique key -> (keys (M,), sums (M, C), counts (M,))."""
    uniq, inv = np.unique(keys, return_inverse=True)
    m = len(uniq)
    sums = np.empty((m, values.shape[1]), dtype=np.float64)
    for c in range(values.shape[1]):
        sums[:, c] = np.bincount(inv, weights=values[:, c], minlength=m)
    if counts is None:
        cnt = np.bincount(inv, minlength=m).astype(np.float64)
    else:
        cnt = np.bincount(inv, weights=counts, minlength=m)
    return uniq, sums, cnt


_LIBC: list = []


def _trim_heap() -> None:
    """Give freed heap memory back to the OS (glibc ``malloc_trim``): the fusion frees many mid-sized arrays, which
    would otherwise keep the resident size creeping up on long drives. No-op elsewhere."""
    if not _LIBC:
        try:
            import ctypes

            _LIBC.append(ctypes.CDLL("libc.so.6").malloc_trim)
        except (OSError, AttributeError):
            _LIBC.append(None)
    if _LIBC[0] is not None:
        _LIBC[0](0)


class _Tile:
    """Voxels of one tile: sorted ``keys`` (M,), ``sums`` (M, 6) of x y z r g b, ``counts`` (M,); pending parts."""

    __slots__ = ("keys", "sums", "counts", "pending", "pending_n")

    def __init__(self) -> None:
        self.keys = np.zeros(0, np.int64)
        self.sums = np.zeros((0, 6), np.float64)
        self.counts = np.zeros(0, np.float64)
        self.pending: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self.pending_n = 0

    def merge(self) -> None:
        """Merge the pending voxels: aggregate them, add in place where the key exists (binary search in the sorted
        keys), insert where it is new."""
        if not self.pending:
            return
        if len(self.pending) == 1:
            keys, sums, cnt = self.pending[0]
        else:
            keys, sums, cnt = _aggregate(
                np.concatenate([p[0] for p in self.pending]),
                np.concatenate([p[1] for p in self.pending]),
                np.concatenate([p[2] for p in self.pending]),
            )
        self.pending, self.pending_n = [], 0
        if not len(self.keys):
            self.keys, self.sums, self.counts = keys, sums, cnt
            return
        pos = np.searchsorted(self.keys, keys)
        at = np.minimum(pos, len(self.keys) - 1)
        hit = self.keys[at] == keys
        self.sums[at[hit]] += sums[hit]  # keys are unique: no repeated index
        self.counts[at[hit]] += cnt[hit]
        new = ~hit
        if new.any():
            self.keys = np.insert(self.keys, pos[new], keys[new])
            self.sums = np.insert(self.sums, pos[new], sums[new], axis=0)
            self.counts = np.insert(self.counts, pos[new], cnt[new])

    def records(self) -> np.ndarray:
        self.merge()
        return _records(self.sums, self.counts)


def _records(sums: np.ndarray, cnt: np.ndarray) -> np.ndarray:
    """Voxel sums (M, 6) and counts (M,) -> PLY vertex records of the voxels' mean points and colors."""
    mean = sums / cnt[:, None]
    return vertex_records(mean[:, :3], np.clip(np.round(mean[:, 3:6]), 0, 255).astype(np.uint8))


class VoxelFusion:
    """Streaming voxel-grid fusion of colored world-frame points (see the module docstring).

    The grid is split into cubic tiles of ``tile`` voxels a side, each with its own sorted voxel arrays, so that
    merging and spilling work on small arrays (no whole-map copies: memory does not spike as the map grows).

    Args:
        voxel: voxel edge (meters, or relative units when unscaled).
        keep_radius: tiles whose nearest point is farther than this from the camera position are finalized and
            spilled to disk (None: never).
        merge_every: merge a tile's pending voxels into it once they exceed this many.
        spill_dir: folder of the temporary spill file (default: the system's temp folder).
        tile: tile edge in voxels.
    """

    def __init__(
        self,
        voxel: float,
        keep_radius: float | None = None,
        merge_every: int = 20_000,
        spill_dir: str | Path | None = None,
        tile: int = 64,
    ):
        if not (voxel > 0):
            raise DlnetError(f"--voxel must be positive, got {voxel}")
        self.voxel = float(voxel)
        self.keep_radius = keep_radius
        self.merge_every = int(merge_every)
        self.spill_dir = str(spill_dir) if spill_dir is not None else None
        self.tile = int(tile)
        self.tiles: dict[tuple[int, int, int], _Tile] = {}
        self._spills = 0
        self._spill = None
        self.spilled = 0
        self.points_in = 0
        self.dropped_out_of_range = 0
        self.position = np.zeros(3)

    def add(self, points: np.ndarray, colors: np.ndarray, position: np.ndarray | None = None) -> None:
        """Add (N, 3) world points with (N, 3) uint8 colors; ``position`` = current camera centre (for spilling)."""
        if position is not None:
            self.position = np.asarray(position, dtype=np.float64)
        if len(points):
            ijk = np.floor(points / self.voxel)
            ok = np.all(np.abs(ijk) < _OFF - 1, axis=1) & np.all(np.isfinite(points), axis=1)
            if not ok.all():
                self.dropped_out_of_range += int((~ok).sum())
                ijk, points, colors = ijk[ok], points[ok], colors[ok]
            self.points_in += len(points)
            vals = np.concatenate([points.astype(np.float64), colors.astype(np.float64)], axis=1)
            keys, sums, cnt = _aggregate(_pack(ijk.astype(np.int64)), vals)
            tij = _unpack(keys) // self.tile  # (M, 3) tile coordinates of the frame's voxels
            tkey = _pack(tij)
            order = np.argsort(tkey, kind="stable")  # keys stay sorted within a tile
            tkey = tkey[order]
            starts = np.flatnonzero(np.r_[True, tkey[1:] != tkey[:-1]])
            ends = np.r_[starts[1:], len(tkey)]
            for a, b in zip(starts.tolist(), ends.tolist(), strict=True):
                sel = order[a:b]
                t = tuple(int(v) for v in tij[sel[0]])
                tile = self.tiles.get(t)
                if tile is None:
                    tile = self.tiles[t] = _Tile()
                tile.pending.append((keys[sel], sums[sel], cnt[sel]))
                tile.pending_n += b - a
                if tile.pending_n >= self.merge_every:
                    tile.merge()
        self._spill_far()

    def _spill_far(self) -> None:
        if self.keep_radius is None or not self.tiles:
            return
        size = self.tile * self.voxel
        coords = np.array(list(self.tiles), dtype=np.float64) * size  # tile min corners
        nearest = np.clip(self.position, coords, coords + size)
        far = np.sum((nearest - self.position) ** 2, axis=1) > self.keep_radius**2
        if far.any():
            for t in [t for t, f in zip(list(self.tiles), far.tolist(), strict=True) if f]:
                self._write_spill(self.tiles.pop(t).records())
            self._spills += 1
            if self._spills % 4 == 0:
                _trim_heap()

    def merge(self) -> None:
        """Merge every tile's pending voxels, then spill the far tiles."""
        for tile in self.tiles.values():
            tile.merge()
        self._spill_far()

    def _write_spill(self, rec: np.ndarray) -> None:
        if self._spill is None:
            self._spill = tempfile.TemporaryFile(dir=self.spill_dir, prefix=".dlnet-fusion-")
        self._spill.write(rec.tobytes())
        self.spilled += len(rec)

    @property
    def in_memory(self) -> int:
        """Voxels held in memory (merged)."""
        return sum(len(t.keys) for t in self.tiles.values())

    def __len__(self) -> int:
        """Fused points so far (spilled + in memory; call :meth:`merge` first for an exact count)."""
        return self.spilled + self.in_memory

    def chunks(self, size: int = 262_144) -> Iterator[np.ndarray]:
        """All fused points as PLY-dtype record chunks (spilled first, then the tiles in memory). Merges first."""
        self.merge()
        if self._spill is not None:
            self._spill.flush()
            self._spill.seek(0)
            while True:
                data = self._spill.read(size * VERTEX_DTYPE.itemsize)
                if not data:
                    break
                yield np.frombuffer(data, dtype=VERTEX_DTYPE)
                del data
                _trim_heap()
            self._spill.seek(0, os.SEEK_END)
        for t in self.tiles.values():
            if len(t.keys):
                yield t.records()

    def points(self) -> tuple[np.ndarray, np.ndarray]:
        """All fused points in memory: (N, 3) float32, (N, 3) uint8 (for tests and small clouds)."""
        recs = list(self.chunks())
        rec = np.concatenate(recs) if recs else np.zeros(0, VERTEX_DTYPE)
        pts = np.stack([rec["x"], rec["y"], rec["z"]], axis=1).astype(np.float32)
        col = np.stack([rec["red"], rec["green"], rec["blue"]], axis=1).astype(np.uint8)
        return pts, col

    def write_ply(self, path: str | Path) -> int:
        """Stream every fused point into a colored PLY (:func:`dlnet_cli.io.ply.ply_writer`), atomically.

        Returns the number of points.
        """
        self.merge()
        n = len(self)
        with ply_writer(path, n, comment="dlnet fused point cloud") as write:
            for rec in self.chunks():
                write(rec)
        return n

    def close(self) -> None:
        """Delete the spill file."""
        if self._spill is not None:
            self._spill.close()
            self._spill = None

    def __enter__(self) -> VoxelFusion:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class TsdfMesher:
    """TSDF fusion of depth frames into a triangle mesh (Open3D ``ScalableTSDFVolume``, colored).

    Args:
        voxel: TSDF voxel size; the truncation distance is ``4 * voxel``.
        max_depth: depth beyond this is ignored.
        K: (3, 3) intrinsics of the depth maps; size: their ``(width, height)``.
    """

    def __init__(self, voxel: float, max_depth: float, K: np.ndarray, size: tuple[int, int]):
        import open3d as o3d

        self.o3d = o3d
        self.max_depth = float(max_depth)
        self.volume = o3d.pipelines.integration.ScalableTSDFVolume(
            voxel_length=float(voxel),
            sdf_trunc=4.0 * float(voxel),
            color_type=o3d.pipelines.integration.TSDFVolumeColorType.RGB8,
        )
        w, h = size
        self.intrinsic = o3d.camera.PinholeCameraIntrinsic(
            int(w), int(h), float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])
        )
        self.frames = 0

    def integrate(self, rgb: np.ndarray, depth: np.ndarray, cam_to_world: np.ndarray) -> None:
        """Integrate one (h, w, 3) uint8 frame with its (h, w) depth (0 = invalid) and 4x4 camera-to-world pose."""
        o3d = self.o3d
        color = o3d.geometry.Image(np.ascontiguousarray(rgb, dtype=np.uint8))
        dimg = o3d.geometry.Image(np.ascontiguousarray(depth, dtype=np.float32))
        rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
            color, dimg, depth_scale=1.0, depth_trunc=self.max_depth, convert_rgb_to_intensity=False
        )
        self.volume.integrate(rgbd, self.intrinsic, np.linalg.inv(cam_to_world))
        self.frames += 1

    def write(self, path: str | Path) -> tuple[int, int] | None:
        """Extract the mesh and write it as a PLY atomically. Returns (vertices, triangles), or None (nothing written)
        when the mesh is empty."""
        mesh = self.volume.extract_triangle_mesh()
        nv, nt = len(mesh.vertices), len(mesh.triangles)
        if nv == 0 or nt == 0:
            return None
        mesh.compute_vertex_normals()
        with atomic_path(path) as tmp:
            if not self.o3d.io.write_triangle_mesh(str(tmp), mesh, write_ascii=False):
                raise DlnetError(f"Open3D could not write the mesh {path}")
        return nv, nt
