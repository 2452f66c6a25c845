"""GeoJSON (RFC 7946) trajectories: a WGS84 ``LineString`` of the camera path plus one ``Point`` per frame with its
time, and optionally the raw GPS fixes (``Point`` features with ``kind: "gps_fix"`` and ``rejected``). Coordinates
are ``[longitude, latitude, height]`` (degrees, meters), as RFC 7946 orders them; written atomically. QGIS,
geojson.io and every web map read it."""

from __future__ import annotations

import json
import math
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from dlnet_cli.io.atomic import write_text


def _coords(lat: np.ndarray, lon: np.ndarray, h: np.ndarray) -> list[list[float]]:
    return [[round(float(x), 9), round(float(y), 9), round(float(z), 3)] for x, y, z in zip(lon, lat, h, strict=True)]


def _utc(t: float, utc0: float | None) -> str | None:
    if utc0 is None or not math.isfinite(t):
        return None
    return datetime.fromtimestamp(utc0 + t, tz=UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def write_trajectory_geojson(
    path: str | Path,
    lat: np.ndarray,
    lon: np.ndarray,
    h: np.ndarray,
    times: np.ndarray,
    frames: np.ndarray | None = None,
    utc0: float | None = None,
    fixes: dict | None = None,
    properties: dict | None = None,
) -> None:
    """Write the trajectory ``lat``, ``lon`` (N,) degrees, ``h`` (N,) m at ``times`` (N,) s (video clock) as a
    GeoJSON FeatureCollection: the LineString first (its ``properties``), then a Point per frame (``frame``:
    ``frames`` (N,) input indices, ``time_s``, ``utc`` when ``utc0``, the POSIX time of time 0, is known).
    ``fixes``: ``{"lat", "lon", "h", "times", "rejected"}`` arrays of the raw GPS fixes, added as Points."""
    frames = np.arange(len(lat)) if frames is None else np.asarray(frames)
    coords = _coords(lat, lon, h)
    feats = [{"type": "Feature", "geometry": {"type": "LineString", "coordinates": coords},
              "properties": {"kind": "trajectory", **(properties or {})}}]
    for c, f, t in zip(coords, frames, times, strict=True):
        feats.append({"type": "Feature", "geometry": {"type": "Point", "coordinates": c},
                      "properties": {"kind": "frame", "frame": int(f), "time_s": round(float(t), 4),
                                     "utc": _utc(float(t), utc0)}})
    if fixes is not None:
        for c, t, r in zip(_coords(fixes["lat"], fixes["lon"], fixes["h"]), fixes["times"], fixes["rejected"],
                           strict=True):
            feats.append({"type": "Feature", "geometry": {"type": "Point", "coordinates": c},
                          "properties": {"kind": "gps_fix", "time_s": round(float(t), 4), "rejected": bool(r),
                                         "utc": _utc(float(t), utc0)}})
    write_text(path, json.dumps({"type": "FeatureCollection", "features": feats}) + "\n")
