"""GPS files -> speed (m/s) over time (s), interpolated to frame times, with validation.

Formats (detected from the content):

* **CSV** with a header row, columns matched case-insensitively:
  ``time,speed`` (seconds, m/s; ``t``/``timestamp`` and ``speed_mps``/``v`` also accepted) or
  ``time,lat,lon`` (degrees; ``latitude``/``longitude``/``lng`` accepted): speed from the haversine distance of
  consecutive fixes divided by their time difference, placed at the midpoint time.
* **GPX**: ``<trkpt lat= lon=>`` with ``<time>`` (ISO 8601); a ``<speed>`` child (m/s) is used when every point has
  one, else speeds come from haversine distances. Times are relative to the first point.
* **NMEA**: ``$GPRMC`` / ``$GNRMC`` sentences (other sentences are ignored); speed over ground in knots
  (x 0.514444 = m/s); times (date + UTC time) relative to the first valid fix; sentences with status ``V``
  (no fix) or a wrong ``*hh`` checksum are skipped.

CSV times are seconds from the video's start. Absolute times (GPX, NMEA) start at 0 at the first fix; use
``offset`` to shift them.

Validation: at least 2 samples, finite numbers, non-negative speeds, strictly increasing times. Coverage of the
video (:func:`speeds_at`): no overlap is an error; partial coverage is a warning naming the uncovered span (speeds
there are held at the nearest sample).
"""

from __future__ import annotations

import csv
import io
import math
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from dlnet_cli.errors import DlnetError
from dlnet_cli.io.userfiles import read_text

EARTH_RADIUS_M = 6371008.8
KNOTS_TO_MPS = 1852.0 / 3600.0
_TIME_KEYS = ("time", "t", "timestamp", "time_s", "seconds", "sec")
_SPEED_KEYS = ("speed", "speed_mps", "speed_m_s", "v", "velocity")
_LAT_KEYS = ("lat", "latitude")
_LON_KEYS = ("lon", "lng", "long", "longitude")


@dataclass(frozen=True)
class GpsTrack:
    """Speed samples: ``times`` (N,) seconds, strictly increasing; ``speeds`` (N,) m/s; ``fmt`` the file format."""

    times: np.ndarray
    speeds: np.ndarray
    fmt: str
    path: str = ""
    cover: tuple[float, float] | None = None  # time span of the fixes (speeds from positions sit at midpoints)

    @property
    def span(self) -> tuple[float, float]:
        """Seconds covered by the file: first to last fix."""
        if self.cover is not None:
            return self.cover
        return float(self.times[0]), float(self.times[-1])


def haversine(lat1: np.ndarray, lon1: np.ndarray, lat2: np.ndarray, lon2: np.ndarray) -> np.ndarray:
    """Great-circle distance in meters between points given in degrees (broadcasting)."""
    p1, p2 = np.radians(lat1), np.radians(lat2)
    dphi = p2 - p1
    dlmb = np.radians(np.asarray(lon2) - np.asarray(lon1))
    a = np.sin(dphi / 2) ** 2 + np.cos(p1) * np.cos(p2) * np.sin(dlmb / 2) ** 2
    return 2 * EARTH_RADIUS_M * np.arcsin(np.sqrt(np.clip(a, 0.0, 1.0)))


def _speeds_from_fixes(path: Path, t: np.ndarray, lat: np.ndarray, lon: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    if np.any(np.abs(lat) > 90) or np.any(np.abs(lon) > 180):
        raise DlnetError(f"GPS file {path}: latitude/longitude out of range (degrees expected)")
    _check_times(path, t)
    d = haversine(lat[:-1], lon[:-1], lat[1:], lon[1:])
    return 0.5 * (t[:-1] + t[1:]), d / np.diff(t)


def _check_times(path: Path, t: np.ndarray, rows: list[int] | None = None) -> None:
    if len(t) < 2:
        raise DlnetError(f"GPS file {path}: needs at least 2 samples, found {len(t)}")
    bad = np.nonzero(np.diff(t) <= 0)[0]
    if len(bad):
        i = int(bad[0]) + 1
        where = f"row {rows[i]}" if rows else f"sample {i + 1}"
        raise DlnetError(
            f"GPS file {path}: times are not strictly increasing ({where}: {t[i]:g} s after {t[i - 1]:g} s)"
        )


def _pick(header: list[str], keys: tuple[str, ...]) -> int | None:
    for k in keys:
        if k in header:
            return header.index(k)
    return None


def _load_csv(path: Path, text: str) -> GpsTrack:
    reader = csv.reader(io.StringIO(text))
    rows = [(i, r) for i, r in enumerate(reader, start=1) if r and any(c.strip() for c in r)]
    rows = [(i, r) for i, r in rows if not r[0].lstrip().startswith("#")]
    if not rows:
        raise DlnetError(f"GPS file {path} is empty")
    header = [c.strip().lower() for c in rows[0][1]]
    ti = _pick(header, _TIME_KEYS)
    si = _pick(header, _SPEED_KEYS)
    la, lo = _pick(header, _LAT_KEYS), _pick(header, _LON_KEYS)
    if ti is None or (si is None and (la is None or lo is None)):
        raise DlnetError(
            f"GPS file {path}: CSV header must name 'time,speed' or 'time,lat,lon' columns, got {','.join(header)!r}"
        )
    cols = [ti, si] if si is not None else [ti, la, lo]
    values: list[list[float]] = []
    line_nos: list[int] = []
    for line_no, r in rows[1:]:
        try:
            vals = [float(r[c]) for c in cols]
        except (IndexError, ValueError):
            raise DlnetError(f"GPS file {path}: line {line_no}: expected numbers in columns {cols}, got {r}") from None
        if not all(math.isfinite(v) for v in vals):
            raise DlnetError(f"GPS file {path}: line {line_no}: NaN or infinite value")
        values.append(vals)
        line_nos.append(line_no)
    arr = np.asarray(values, dtype=np.float64).reshape(-1, len(cols))
    t = arr[:, 0]
    _check_times(path, t, line_nos)
    if si is not None:
        v = arr[:, 1]
        if np.any(v < 0):
            i = int(np.nonzero(v < 0)[0][0])
            raise DlnetError(f"GPS file {path}: line {line_nos[i]}: negative speed {v[i]:g}")
        return GpsTrack(t, v, "csv time,speed", str(path))
    tm, v = _speeds_from_fixes(path, t, arr[:, 1], arr[:, 2])
    return GpsTrack(tm, v, "csv time,lat,lon", str(path), (float(t[0]), float(t[-1])))


def _iso_seconds(text: str) -> float:
    s = text.strip().replace("Z", "+00:00")
    dt = datetime.fromisoformat(s)
    if dt.tzinfo is None:
        dt = dt.replace(tzinfo=UTC)
    return dt.timestamp()


def _load_gpx(path: Path, text: str) -> GpsTrack:
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise DlnetError(f"GPS file {path}: not valid GPX/XML ({exc})") from None
    t, lat, lon, spd = [], [], [], []
    for el in root.iter():
        if el.tag.rsplit("}", 1)[-1] != "trkpt":
            continue
        children = {c.tag.rsplit("}", 1)[-1]: c for c in el.iter() if c is not el}
        try:
            lat.append(float(el.attrib["lat"]))
            lon.append(float(el.attrib["lon"]))
            t.append(_iso_seconds(children["time"].text or ""))
        except (KeyError, ValueError):
            raise DlnetError(f"GPS file {path}: a trkpt lacks a valid lat, lon or time") from None
        s = children.get("speed")
        spd.append(float(s.text) if s is not None and s.text else math.nan)
    if not t:
        raise DlnetError(f"GPS file {path}: GPX holds no trkpt points")
    ta = np.asarray(t) - t[0]
    va = np.asarray(spd)
    if np.all(np.isfinite(va)):
        _check_times(path, ta)
        if np.any(va < 0):
            raise DlnetError(f"GPS file {path}: negative speed")
        return GpsTrack(ta, va, "gpx speed", str(path))
    tm, v = _speeds_from_fixes(path, ta, np.asarray(lat), np.asarray(lon))
    return GpsTrack(tm, v, "gpx", str(path), (float(ta[0]), float(ta[-1])))


_NMEA_RE = re.compile(r"^\$(G[PNLA]RMC),([^*]*)(?:\*([0-9A-Fa-f]{2}))?\s*$")


def _load_nmea(path: Path, text: str) -> GpsTrack:
    t, v = [], []
    seen = 0
    for line_no, line in enumerate(text.splitlines(), start=1):
        line = line.strip()
        if not line.startswith("$") or "RMC," not in line[:7]:
            continue
        seen += 1
        m = _NMEA_RE.match(line)
        if not m:
            raise DlnetError(f"GPS file {path}: line {line_no}: malformed RMC sentence")
        body = line[1 : line.index("*")] if "*" in line else line[1:]
        if m.group(3) is not None:
            chk = 0
            for ch in body:
                chk ^= ord(ch)
            if chk != int(m.group(3), 16):
                continue  # corrupt sentence: skip
        f = m.group(2).split(",")
        if len(f) < 9:
            raise DlnetError(f"GPS file {path}: line {line_no}: RMC sentence has {len(f)} fields, needs 9")
        if f[1] != "A":
            continue  # no fix
        try:
            hh, mm, ss = int(f[0][0:2]), int(f[0][2:4]), float(f[0][4:])
            if f[8]:
                dd, mo, yy = int(f[8][0:2]), int(f[8][2:4]), int(f[8][4:6])
                day = datetime(2000 + yy, mo, dd, tzinfo=UTC).timestamp()
            else:
                day = 0.0
            knots = float(f[6]) if f[6] else 0.0
        except ValueError:
            raise DlnetError(f"GPS file {path}: line {line_no}: malformed time, date or speed field") from None
        t.append(day + hh * 3600 + mm * 60 + ss)
        v.append(knots * KNOTS_TO_MPS)
    if not seen:
        raise DlnetError(f"GPS file {path}: no $GPRMC sentences found")
    if not t:
        raise DlnetError(f"GPS file {path}: no valid fixes (status A) among {seen} RMC sentences")
    ta = np.asarray(t) - t[0]
    _check_times(path, ta)
    va = np.asarray(v)
    if np.any(va < 0):
        raise DlnetError(f"GPS file {path}: negative speed")
    return GpsTrack(ta, va, "nmea rmc", str(path))


def load_gps(path: str | Path, offset: float = 0.0) -> GpsTrack:
    """Read and validate a GPS file (CSV, GPX or NMEA; see the module docstring).

    Args:
        path: the file.
        offset: seconds added to every time (to align absolute GPX/NMEA times with the video).

    Raises:
        DlnetError: missing, unreadable, empty, malformed, non-monotonic times, negative speeds.
    """
    path = Path(path)
    text = read_text(path, "GPS file")
    stripped = text.lstrip()
    if not stripped:
        raise DlnetError(f"GPS file {path} is empty")
    if stripped.startswith("<"):
        track = _load_gpx(path, text)
    elif stripped.startswith("$"):
        track = _load_nmea(path, text)
    else:
        track = _load_csv(path, text)
    if offset:
        c0, c1 = track.span
        track = GpsTrack(track.times + offset, track.speeds, track.fmt, track.path, (c0 + offset, c1 + offset))
    return track


def speeds_at(track: GpsTrack, times: np.ndarray) -> np.ndarray:
    """Linear interpolation of ``track`` at ``times`` (seconds); held at the ends."""
    return np.interp(np.asarray(times, dtype=np.float64), track.times, track.speeds)


def check_coverage(track: GpsTrack, t_start: float, t_end: float, tolerance: float = 1e-3) -> str | None:
    """Check that the track covers the video's ``[t_start, t_end]`` seconds.

    Returns:
        None when covered, else a warning naming the uncovered span(s).

    Raises:
        DlnetError: when the track and the video do not overlap at all.
    """
    g0, g1 = track.span
    if g1 < t_start - tolerance or g0 > t_end + tolerance:
        raise DlnetError(
            f"GPS file {track.path or ''} covers {g0:.2f}-{g1:.2f} s, the video spans {t_start:.2f}-{t_end:.2f} s: "
            "no overlap (are the times seconds from the video's start?)"
        )
    spans = []
    if g0 > t_start + tolerance:
        spans.append(f"{t_start:.2f}-{g0:.2f} s")
    if g1 < t_end - tolerance:
        spans.append(f"{g1:.2f}-{t_end:.2f} s")
    if not spans:
        return None
    return f"GPS does not cover {' and '.join(spans)} of the video; speed held at the nearest GPS sample there"
