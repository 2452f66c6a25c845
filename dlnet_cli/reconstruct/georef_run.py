"""The GPS fusion stage of ``dlnet reconstruct`` (:class:`GeorefStage`) and its georeferenced outputs.

Where the GPS file has positions (at least 3 fixes in the video, and GTSAM installed), every finished frame of the
stream goes through :class:`~dlnet_cli.reconstruct.georef.GpsFusion` before the reconstruction collects it: its
pose becomes the fused one, expressed in the first camera's frame (``inv(X_0) @ X_j``, X the ENU poses: the
existing outputs keep their frame), and its depth and scale become the graph's (the visual steps enter the graph
with a reference scale, the median of the stream's scales over the last 10 s, times the graph's correction). At the
end :meth:`GeorefStage.write` adds ``trajectory_enu.txt`` (TUM, ENU at the first fix), ``trajectory.geojson``
(WGS84) and ``cloud.laz`` (UTM zone of the first fix, heights as the GPS file gives them), and
:meth:`GeorefStage.summary` the run.json entry ``gps_fusion``.
"""

from __future__ import annotations

import dataclasses
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path

import numpy as np

from dlnet_cli.geometry.geodesy import LocalTangentPlane
from dlnet_cli.io.frames import FrameSource
from dlnet_cli.io.geojson import write_trajectory_geojson
from dlnet_cli.io.gps import GpsTrack
from dlnet_cli.io.laz import write_laz
from dlnet_cli.io.trajectories import write_trajectory_tum
from dlnet_cli.reconstruct.fusion import VoxelFusion
from dlnet_cli.reconstruct.georef import FusionOptions, GpsFusion, enu_fixes
from dlnet_cli.reconstruct.run_info import last_time

MIN_FIXES = 3
REF_WINDOW_S = 10.0  # seconds of stream scales in the reference scale's median


def fixes_in_video(track: GpsTrack, t_end: float, tolerance: float = 0.5) -> np.ndarray:
    """Indices of the track's fixes within the video's ``[0, t_end]`` seconds (+- ``tolerance``)."""
    t = track.fixes.times
    return np.nonzero((t >= -tolerance) & (t <= t_end + tolerance))[0]


class GeorefStage:
    """Frames through the GPS fusion to ``downstream`` (see the module docstring). Use :meth:`create`."""

    def __init__(self, track: GpsTrack, downstream: Callable, opts: FusionOptions | None = None):
        import gtsam  # noqa: F401 - fail here (the caller turns it into a warning), not mid-run

        self.track = track
        self.opts = opts or FusionOptions()
        fx = track.fixes
        i0 = int(fixes_in_video(track, np.inf)[0])
        h0 = float(fx.alt[i0]) if np.isfinite(fx.alt[i0]) else 0.0
        self.plane = LocalTangentPlane(float(fx.lat[i0]), float(fx.lon[i0]), h0)
        self.fixes = enu_fixes(fx, self.plane, self.opts)
        self.fusion = GpsFusion(self.fixes, self.opts)
        self.downstream = downstream
        self.X0: np.ndarray | None = None  # ENU pose of the first frame: output frame -> ENU
        self.corrections: list[float] = []  # per frame: final scale / the stream's
        self._recent: deque[tuple[float, float]] = deque()  # (time, stream scale) of the last REF_WINDOW_S
        self._ref: dict[int, tuple[float, float]] = {}  # position -> (reference scale, stream scale), in the window
        self._prev: tuple | None = None
        self.seconds = 0.0

    @classmethod
    def create(cls, track: GpsTrack | None, source: FrameSource, downstream: Callable, warnings: list[str],
               opts: FusionOptions | None = None) -> GeorefStage | None:
        """The stage, or None (with a warning where positions exist but cannot be fused) when the track has no
        positions, fewer than 3 fixes within the video ``source``'s time span, or GTSAM is missing."""
        if track is None or track.fixes is None:
            return None
        n = len(fixes_in_video(track, last_time(source)))
        if n < MIN_FIXES:
            warnings.append(f"the GPS file has {n} position fix(es) within the video (needs {MIN_FIXES}): speed only, "
                            "no fusion and no georeferenced outputs")
            return None
        try:
            return cls(track, downstream, opts)
        except ImportError:
            warnings.append("GPS positions not fused (GTSAM is missing: pip install 'dlnet-cli[gps]'): speed only, "
                            "no georeferenced outputs")
            return None

    def add(self, res) -> None:
        """One finished :class:`~dlnet_cli.reconstruct.stream.FrameResult` of the stream (visual pose)."""
        t0 = time.perf_counter()
        out = self.fusion.push(res.position, res.frame.time, self._reference_chain(res), res)
        self.seconds += time.perf_counter() - t0
        self._emit(out)

    def _reference_chain(self, res) -> np.ndarray:
        """The frame's visual pose (4, 4) re-chained with the *reference scale*, the median of the stream's per-frame
        scales over the last :data:`REF_WINDOW_S` seconds: the graph's starting value, without the per-frame
        scale's GPS noise (speeds from noisy positions vary by tens of % from second to second); the graph's
        correction ``s`` multiplies it."""
        stream_s = float(res.scale)
        if self._prev is None:
            V = np.asarray(res.pose, np.float64)
        else:
            pose, prev_s, prev_ref, prev_V = self._prev
            step = np.linalg.inv(pose) @ res.pose  # translation times the previous frame's stream scale
            step[:3, 3] *= prev_ref / prev_s if prev_s > 0 else 1.0
            V = prev_V @ step
        self._recent.append((float(res.frame.time), stream_s))
        while self._recent[0][0] < res.frame.time - REF_WINDOW_S:
            self._recent.popleft()
        ref = float(np.median([v for _, v in self._recent]))
        self._prev = (np.asarray(res.pose, np.float64), stream_s, ref, V)
        self._ref[res.position] = (ref, stream_s)
        return V

    def finish(self) -> None:
        """Release the frames still in the window (end of the stream, or Ctrl-C)."""
        t0 = time.perf_counter()
        out = self.fusion.finish()
        self.seconds += time.perf_counter() - t0
        self._emit(out)

    def _emit(self, released: list) -> None:
        for res, X, s in released:
            if self.X0 is None:
                self.X0 = X
            fused = self.fusion.failed is None
            res.pose = np.linalg.inv(self.X0) @ X if fused else res.pose
            ref, stream_s = self._ref.pop(res.position)
            c = float(s) * ref / stream_s if fused and stream_s > 0 else 1.0  # final scale / the stream's
            if c != 1.0:
                res.depth = res.depth * np.float32(c)
                res.scale = res.scale * c
            self.corrections.append(c)
            self.downstream(res)

    @property
    def ok(self) -> bool:
        """The positions were fused (georeferenced outputs can be written)."""
        return self.fusion.failed is None and self.X0 is not None

    def write(self, out: Path, P: np.ndarray, T: np.ndarray, frames: np.ndarray, fusion: VoxelFusion) -> list[str]:
        """Write ``trajectory_enu.txt``, ``trajectory.geojson`` and ``cloud.laz`` into ``out`` from the run's poses
        ``P`` (N, 4, 4) in the first camera's frame at ``T`` (N,) s (input ``frames`` (N,)) and its fused cloud
        (records in the first camera's frame); returns the file names."""
        X = self.X0 @ P
        write_trajectory_tum(out / "trajectory_enu.txt", T, X)
        lat, lon, h = self.plane.to_geodetic(X[:, :3, 3])
        idx = fixes_in_video(self.track, float(T[-1]))
        rejected = {r["fix"] for r in self.fusion.summary()["rejected"]}
        fx = self.track.fixes
        fixes = {"lat": fx.lat[idx], "lon": fx.lon[idx], "h": np.where(np.isfinite(fx.alt[idx]), fx.alt[idx],
                 self.plane.h0), "times": fx.times[idx], "rejected": [int(i) in rejected for i in idx]}
        write_trajectory_geojson(out / "trajectory.geojson", lat, lon, h, T, frames, self.track.utc0, fixes,
                                 {"source": "dlnet reconstruct, GPS-fused", "gps": self.track.path})
        R, t = self.X0[:3, :3], self.X0[:3, 3]
        utm = self.plane.utm_crs()
        self.laz_points = write_laz(out / "cloud.laz", fusion.chunks(), lambda p: self.plane.to_utm(p @ R.T + t),
                                    utm, self.plane.to_utm(t[None])[0])
        self.utm = f"EPSG:{utm.to_epsg()}"
        return ["trajectory_enu.txt", "trajectory.geojson", "cloud.laz"]

    def summary(self, files: list[str] | None) -> dict:
        """The run.json entry ``gps_fusion``: origin, solver, window, fixes used / rejected with residuals (m), the
        per-frame residual (m, of the fix attached to the frame; None without), the graph's scale correction."""
        fu = self.fusion
        per_frame: list[float | None] = [None] * len(self.corrections)
        for i, r in fu.residuals.items():
            j = fu.fix_frame[i]
            if j < len(per_frame):
                per_frame[j] = r if per_frame[j] is None else max(per_frame[j], r)
        c = np.asarray(self.corrections) if self.corrections else np.ones(1)
        return {
            "fused": self.ok,
            "failed": fu.failed,
            "origin": {"lat": self.plane.lat0, "lon": self.plane.lon0, "h": self.plane.h0},
            "enu": "east-north-up at the first fix in the video (m); trajectory_enu.txt",
            "laz_crs": getattr(self, "utm", None),
            "laz_points": getattr(self, "laz_points", None),
            "files": files or [],
            "solver": "GTSAM BatchFixedLagSmoother (Levenberg-Marquardt); Cauchy kernel on the GPS factors",
            "window": "sliding, fixed lag",
            "options": dataclasses.asdict(self.opts),
            **fu.summary(),
            "residual_per_frame": per_frame,
            "scale_correction": {"median": float(np.median(c)), "min": float(c.min()), "max": float(c.max()),
                                 "per_frame": self.corrections},
            "seconds": self.seconds,
        }
