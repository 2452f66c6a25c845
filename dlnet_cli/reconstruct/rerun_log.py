"""``dlnet reconstruct --rerun run.rrd``: the run as a Rerun recording (:class:`RerunLogger`; optional extra
``dlnet-cli[rerun]``, ``rerun-sdk``).

Entities (world = first camera, x right, y down, z forward: ``ViewCoordinates.RDF``; units as the run's):

* ``world/camera``: ``Transform3D`` per frame, the camera-to-world pose (translation + rotation matrix);
* ``world/camera/image``: ``Pinhole`` with the model-resolution K (pixel centers at integer coordinates, as
  Rerun's depth back-projection reads it) and resolution (static: one camera);
* ``world/camera/image/rgb``: the model input ``Image`` (h, w, 3) per frame;
* ``world/camera/image/depth``: ``DepthImage`` (h, w) float32 per frame, ``meter=1.0`` (one unit per meter;
  0 = invalid), so the viewer shows it as a 3D cloud under the pinhole;
* ``world/frame_points`` (``--rerun-points``): the frame's filtered, colored points in the world, per frame;
* at the end, static: ``world/cloud/NNNN`` the fused cloud (``Points3D``, 262144 points each) and
  ``world/trajectory`` the camera path (``LineStrips3D``).

Timelines: ``frame`` (input frame index, a sequence) and ``video_time`` (seconds, a duration). The recording is
streamed to a temporary file beside the destination (memory stays flat however long the video) and renamed onto
it at the end; a failed run deletes it.
"""

from __future__ import annotations

import os
import uuid
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from dlnet_cli.errors import DlnetError
from dlnet_cli.geometry.projection import backproject_np
from dlnet_cli.geometry.se3_numpy import transform_np
from dlnet_cli.inference.preprocess import Preprocessor
from dlnet_cli.reconstruct.fusion import valid_depth_mask
from dlnet_cli.reconstruct.stream import FrameResult

CAMERA = "world/camera"
PINHOLE = "world/camera/image"
CLOUD_BATCH = 262_144  # points per world/cloud/NNNN entity


def _batches(chunks: Iterator[np.ndarray], size: int) -> Iterator[np.ndarray]:
    """Record chunks regrouped into arrays of about ``size`` records (fewer, larger entities for the viewer)."""
    parts, n = [], 0
    for c in chunks:
        parts.append(np.asarray(c))
        n += len(c)
        if n >= size:
            yield np.concatenate(parts)
            parts, n = [], 0
    if parts:
        yield np.concatenate(parts)


def import_rerun():
    """The ``rerun`` module; a one-line DlnetError when the optional extra is not installed."""
    try:
        import rerun
    except ImportError:
        msg = "--rerun needs the Rerun SDK: pip install 'dlnet-cli[rerun]' (or pip install rerun-sdk)"
        raise DlnetError(msg) from None
    return rerun


class RerunLogger:
    """Streams a reconstruct run into a ``.rrd`` file (see the module docstring): :meth:`add` per finished frame,
    :meth:`finish` with the fused cloud and the path (then the file is complete and in place), :meth:`close`
    deletes an unfinished file."""

    def __init__(self, path: str | Path, pre: Preprocessor, points: bool = False, max_depth: float = 40.0,
                 edge_ratio: float = 0.25):
        rr = self.rr = import_rerun()
        self.path = Path(path)
        self.tmp = self.path.with_name(f".{self.path.stem}.tmp-{uuid.uuid4().hex[:12]}{self.path.suffix}")
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise DlnetError(f"cannot create folder {self.path.parent}: {exc.strerror or exc}") from None
        if self.path.is_dir():
            raise DlnetError(f"--rerun {self.path} is a folder (give a file name such as run.rrd)")
        self.K = pre.K.K
        self.points, self.max_depth, self.edge_ratio = points, max_depth, edge_ratio
        self.rec = rr.RecordingStream("dlnet", recording_id=uuid.uuid4())
        self.rec.save(self.tmp)
        self.done = False
        w, h = pre.out_size
        self.rec.log("world", rr.ViewCoordinates.RDF, static=True)
        pinhole = rr.Pinhole(image_from_camera=self.K, resolution=[w, h], camera_xyz=rr.ViewCoordinates.RDF)
        self.rec.log(PINHOLE, pinhole, static=True)

    def add(self, res: FrameResult) -> None:
        """Log frame ``res``: time, pose, image, depth (and its points with ``points``)."""
        rr, rec = self.rr, self.rec
        rec.set_time("frame", sequence=int(res.frame.index))
        rec.set_time("video_time", duration=float(res.frame.time))
        pose = res.pose if res.pose is not None else np.eye(4)
        rec.log(CAMERA, rr.Transform3D(translation=pose[:3, 3], mat3x3=pose[:3, :3]))
        rec.log(f"{PINHOLE}/rgb", rr.Image(res.rgb))
        rec.log(f"{PINHOLE}/depth", rr.DepthImage(np.asarray(res.depth, dtype=np.float32), meter=1.0))
        if self.points:
            mask = valid_depth_mask(res.depth, self.max_depth, edge_ratio=self.edge_ratio)
            pts, idx = backproject_np(res.depth, self.K, mask)
            rec.log("world/frame_points", rr.Points3D(transform_np(pose, pts), colors=res.rgb.reshape(-1, 3)[idx]))

    def finish(self, fusion, poses: np.ndarray) -> dict:
        """Log the fused cloud (a :class:`~dlnet_cli.reconstruct.fusion.VoxelFusion`, streamed in chunks) and the
        path (N, 4, 4) camera-to-world; close and move the file in place. Returns run.json's ``rerun``."""
        rr, rec = self.rr, self.rec
        n = 0
        for k, c in enumerate(_batches(fusion.chunks(), CLOUD_BATCH)):
            xyz = np.stack([c["x"], c["y"], c["z"]], axis=1)
            rgb = np.stack([c["red"], c["green"], c["blue"]], axis=1)
            rec.log(f"world/cloud/{k:04d}", rr.Points3D(xyz, colors=rgb), static=True)
            rec.flush()  # to the file now: memory stays at one batch
            n += len(c)
        rec.log("world/trajectory", rr.LineStrips3D([np.asarray(poses)[:, :3, 3]]), static=True)
        rec.flush()
        rec.disconnect()
        try:
            os.replace(self.tmp, self.path)
        except OSError as exc:
            raise DlnetError(f"cannot write {self.path}: {exc.strerror or exc}") from None
        self.done = True
        return {"file": str(self.path), "cloud_points": n, "timelines": ["frame", "video_time"]}

    def close(self) -> None:
        """Stop logging; delete the file unless :meth:`finish` completed it."""
        if not self.done:
            try:
                self.rec.disconnect()
            finally:
                self.tmp.unlink(missing_ok=True)
            self.done = True
