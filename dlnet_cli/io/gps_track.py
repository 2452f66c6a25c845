"""What a GPS file holds once read (:class:`GpsTrack`: speed samples, and :class:`GpsFixes`: position fixes when the
file has them) and the validation every reader shares (times, lat/lon ranges, speeds from fix distances).

Times are seconds on the video's clock (CSV: as written; GPX / NMEA: from the first fix), both shifted by the
loader's ``offset`` (:func:`dlnet_cli.io.gps.load_gps`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from dlnet_cli.errors import DlnetError

EARTH_RADIUS_M = 6371008.8
KNOTS_TO_MPS = 1852.0 / 3600.0


@dataclass(frozen=True)
class GpsFixes:
    """Position fixes: ``times`` (M,) s, strictly increasing; ``lat``, ``lon`` (M,) degrees (WGS84); ``alt`` (M,)
    m as the file gives it (NaN: unknown); ``accuracy`` (M,) m, the fix's 1-sigma horizontal error when the file
    states it (CSV ``accuracy`` column, NMEA ``GST``; NaN: unknown); ``hdop`` (M,) (NaN: unknown)."""

    times: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    alt: np.ndarray
    accuracy: np.ndarray
    hdop: np.ndarray

    def __len__(self) -> int:
        return len(self.times)

    def shifted(self, offset: float) -> GpsFixes:
        """The same fixes ``offset`` seconds later."""
        return replace(self, times=self.times + offset)


@dataclass(frozen=True)
class GpsTrack:
    """Speed samples: ``times`` (N,) seconds, strictly increasing; ``speeds`` (N,) m/s; ``fmt`` the file format;
    ``fixes`` the position fixes (None: the file has speeds only); ``utc0`` the POSIX time (s) of time 0 when the
    file has absolute times (GPX, NMEA; None for CSV)."""

    times: np.ndarray
    speeds: np.ndarray
    fmt: str
    path: str = ""
    cover: tuple[float, float] | None = None  # time span of the fixes (speeds from positions sit at midpoints)
    fixes: GpsFixes | None = None
    utc0: float | None = None

    @property
    def span(self) -> tuple[float, float]:
        """Seconds covered by the file: first to last fix."""
        if self.cover is not None:
            return self.cover
        return float(self.times[0]), float(self.times[-1])

    def shifted(self, offset: float) -> GpsTrack:
        """The same track ``offset`` seconds later (``--gps-offset``)."""
        c0, c1 = self.span
        return replace(self, times=self.times + offset, cover=(c0 + offset, c1 + offset),
                       fixes=self.fixes.shifted(offset) if self.fixes is not None else None,
                       utc0=self.utc0 - offset if self.utc0 is not None else None)


def haversine(lat1: np.ndarray, lon1: np.ndarray, lat2: np.ndarray, lon2: np.ndarray) -> np.ndarray:
    """Great-circle distance in meters between points given in degrees (broadcasting)."""
    p1, p2 = np.radians(lat1), np.radians(lat2)
    dphi = p2 - p1
    dlmb = np.radians(np.asarray(lon2) - np.asarray(lon1))
    a = np.sin(dphi / 2) ** 2 + np.cos(p1) * np.cos(p2) * np.sin(dlmb / 2) ** 2
    return 2 * EARTH_RADIUS_M * np.arcsin(np.sqrt(np.clip(a, 0.0, 1.0)))


def check_times(path: Path, t: np.ndarray, rows: list[int] | None = None) -> None:
    """At least 2 samples, strictly increasing times (``rows``: the file's line numbers, for the message)."""
    if len(t) < 2:
        raise DlnetError(f"GPS file {path}: needs at least 2 samples, found {len(t)}")
    bad = np.nonzero(np.diff(t) <= 0)[0]
    if len(bad):
        i = int(bad[0]) + 1
        where = f"row {rows[i]}" if rows else f"sample {i + 1}"
        raise DlnetError(
            f"GPS file {path}: times are not strictly increasing ({where}: {t[i]:g} s after {t[i - 1]:g} s)"
        )


def check_lat_lon(path: Path, lat: np.ndarray, lon: np.ndarray) -> None:
    """Latitudes within [-90, 90] and longitudes within [-180, 180] degrees, all finite."""
    lat, lon = np.asarray(lat, np.float64), np.asarray(lon, np.float64)
    if not (np.all(np.isfinite(lat)) and np.all(np.isfinite(lon))) or np.any(np.abs(lat) > 90) or np.any(
            np.abs(lon) > 180):
        raise DlnetError(f"GPS file {path}: latitude/longitude out of range (degrees expected)")


def check_speeds(path: Path, v: np.ndarray, rows: list[int] | None = None) -> None:
    """No negative speed (``rows``: the file's line numbers, for the message)."""
    if np.any(v < 0):
        i = int(np.nonzero(v < 0)[0][0])
        where = f"line {rows[i]}: " if rows else ""
        raise DlnetError(f"GPS file {path}: {where}negative speed {v[i]:g}")


SPEED_MEDIAN = 5
"""Speeds from positions are median-filtered over this many consecutive fix pairs: a position jump (one bad fix)
makes two speed spikes, which the median removes."""


def speeds_from_fixes(path: Path, t: np.ndarray, lat: np.ndarray, lon: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Speeds (m/s) from the haversine distance of consecutive fixes over their time difference, placed at the
    midpoint times, median-filtered over :data:`SPEED_MEDIAN` values (scipy, edges held): ``(times (M-1,),
    speeds (M-1,))``."""
    from scipy.ndimage import median_filter

    check_lat_lon(path, lat, lon)
    check_times(path, t)
    d = haversine(lat[:-1], lon[:-1], lat[1:], lon[1:])
    v = d / np.diff(t)
    if len(v) >= SPEED_MEDIAN:
        v = median_filter(v, size=SPEED_MEDIAN, mode="nearest")
    return 0.5 * (t[:-1] + t[1:]), v


def make_fixes(
    path: Path,
    t: np.ndarray,
    lat: np.ndarray,
    lon: np.ndarray,
    alt: np.ndarray | None = None,
    accuracy: np.ndarray | None = None,
    hdop: np.ndarray | None = None,
) -> GpsFixes:
    """Validated :class:`GpsFixes` (missing columns: NaN); accuracies must be positive where given."""
    t = np.asarray(t, np.float64)
    check_lat_lon(path, lat, lon)
    check_times(path, t)

    def col(a: np.ndarray | None) -> np.ndarray:
        return np.full(len(t), np.nan) if a is None else np.asarray(a, np.float64)

    acc = col(accuracy)
    if np.any(acc <= 0):
        raise DlnetError(f"GPS file {path}: a position accuracy is not positive (meters expected)")
    return GpsFixes(t, np.asarray(lat, np.float64), np.asarray(lon, np.float64), col(alt), acc, col(hdop))
