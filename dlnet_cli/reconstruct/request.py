"""One ``dlnet reconstruct`` run as data (:class:`ReconstructRequest`): every option of the command, so that
``dlnet reconstruct`` and ``dlnet fleet`` (one request per video, run by the same function) describe a run the same
way, and :meth:`ReconstructRequest.record` - what run.json keeps under ``request`` - names everything that changes
the outputs (the files it reads by path and SHA-256), for ``dlnet fleet`` to tell a finished run from one to redo.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

# fields that do not change the outputs (the output folder itself; --no-overlap gives byte-identical outputs)
NOT_RECORDED = ("out", "no_overlap")


@dataclass
class ReconstructRequest:
    """The options of ``dlnet reconstruct`` (same names, same defaults; paths as given). A new option of the
    command is a new field here (``dlnet fleet`` then passes it to every video)."""

    input: Path
    out: Path = Path("reconstruction")
    intrinsics: Path | None = None
    fov: float | None = None  # degrees
    gps: Path | None = None
    gps_offset: float = 0.0  # seconds added to the GPS file's times
    camera_height: float | None = None  # m
    no_refine_poses: bool = False
    pose_stride: str = "auto"  # "auto" or a whole number >= 1 (reconstruct/pose_stride.py)
    voxel: float = 0.1  # m
    max_depth: float = 40.0  # m
    every: int = 1
    mesh: bool = False
    save_frames: bool = False
    rerun: Path | None = None
    rerun_points: bool = False
    gt_poses: Path | None = None
    weights: Path | None = None
    max_frames: int | None = None
    crop: str | None = None
    no_crop: bool = False
    fps: float | None = None
    scale_window: int | None = None
    device: str = "cpu"
    adapt: bool = False
    adapt_minutes: float = 5.0
    backend: str = "torch"
    precision: str = "fp32"
    threads: int | None = None
    no_sky_mask: bool = False
    mask: Path | None = None  # --mask FILE.png: the user's static mask (white = use)
    no_static_mask: bool = False
    no_overlap: bool = False

    def record(self) -> dict:
        """The options that change the outputs, as JSON values: files as ``{"path", "sha256"}`` (the weights: the
        bundled ones when none are given), the rest as they are. Equal records + equal code = the same outputs."""
        rec: dict = {}
        for f in dataclasses.fields(self):
            if f.name in NOT_RECORDED:
                continue
            value = getattr(self, f.name)
            if f.name == "input":
                rec[f.name] = str(value)
            elif isinstance(value, Path):
                rec[f.name] = {"path": str(value), "sha256": file_sha256(value) if f.name != "rerun" else None}
            else:
                rec[f.name] = value
        if self.weights is None:
            from dlnet_cli.models.weights import default_weights_path

            path = default_weights_path()
            rec["weights"] = {"path": None, "sha256": file_sha256(path)}
        return rec


def file_sha256(path: str | Path) -> str | None:
    """SHA-256 (hex) of a file's bytes; None when it cannot be read (the run then reports the problem). Cached by
    path, size and modification time: a fleet hashes the shared weights once."""
    try:
        st = os.stat(path)
    except OSError:
        return None
    return _sha256_cached(str(Path(path).resolve()), st.st_size, st.st_mtime_ns)


@lru_cache(maxsize=256)
def _sha256_cached(path: str, size: int, mtime_ns: int) -> str | None:
    h = hashlib.sha256()
    try:
        with open(path, "rb") as f:
            for chunk in iter(lambda: f.read(1 << 20), b""):
                h.update(chunk)
    except OSError:
        return None
    return h.hexdigest()
