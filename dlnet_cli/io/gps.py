"""GPS files -> speed (m/s) over time (s), interpolated to frame times, and position fixes (lat/lon degrees) where
the file has them, with validation (:func:`load_gps`).

Formats (detected from the content):

* **CSV** with a header row, columns matched case-insensitively: ``time`` (seconds; ``t``/``timestamp`` also
  accepted) and ``speed`` (m/s; ``speed_mps``/``v``) and/or ``lat,lon`` (degrees; ``latitude``/``longitude``/``lng``
  accepted), optional ``alt`` (m; ``altitude``/``ele``/``height``) and ``accuracy`` (m, 1-sigma horizontal;
  ``hacc``/``sigma``; empty cells of the optional columns are unknown). Without a speed column, speeds come from the
  haversine distance of consecutive fixes divided by their time difference, placed at the midpoint time.
* **GPX** (``gpxpy``) and **NMEA** (``pynmea2``: RMC, GGA, GST): :mod:`dlnet_cli.io.gps_formats`.

CSV times are seconds from the video's start. Absolute times (GPX, NMEA) start at 0 at the first fix; ``offset``
(``--gps-offset``) shifts either.

Validation: at least 2 samples, finite numbers, non-negative speeds, strictly increasing times, latitudes within
+-90 and longitudes within +-180 degrees. Coverage of the video (:func:`check_coverage`): no overlap is an error;
partial coverage is a warning naming the uncovered span (speeds there are held at the nearest sample).
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

import numpy as np

from dlnet_cli.errors import DlnetError
from dlnet_cli.io.gps_formats import load_gpx, load_nmea
from dlnet_cli.io.gps_track import (  # noqa: F401 - re-exported: the GPS names live here for callers
    EARTH_RADIUS_M,
    KNOTS_TO_MPS,
    GpsFixes,
    GpsTrack,
    check_speeds,
    check_times,
    haversine,
    make_fixes,
    speeds_from_fixes,
)
from dlnet_cli.io.userfiles import read_text

_TIME_KEYS = ("time", "t", "timestamp", "time_s", "seconds", "sec")
_SPEED_KEYS = ("speed", "speed_mps", "speed_m_s", "v", "velocity")
_LAT_KEYS = ("lat", "latitude")
_LON_KEYS = ("lon", "lng", "long", "longitude")
_ALT_KEYS = ("alt", "altitude", "ele", "elevation", "height", "alt_m")
_ACC_KEYS = ("accuracy", "hacc", "horizontal_accuracy", "h_accuracy", "accuracy_m", "sigma")


def _pick(header: list[str], keys: tuple[str, ...]) -> int | None:
    for k in keys:
        if k in header:
            return header.index(k)
    return None


def _csv_rows(path: Path, text: str) -> tuple[list[str], list[tuple[int, list[str]]]]:
    """The lower-cased header and the numbered data rows (blank lines and ``#`` comments dropped)."""
    reader = csv.reader(io.StringIO(text))
    rows = [(i, r) for i, r in enumerate(reader, start=1) if r and any(c.strip() for c in r)]
    rows = [(i, r) for i, r in rows if not r[0].lstrip().startswith("#")]
    if not rows:
        raise DlnetError(f"GPS file {path} is empty")
    return [c.strip().lower() for c in rows[0][1]], rows[1:]


def _csv_values(path: Path, rows, cols: list[int], optional: list[int | None]) -> tuple[np.ndarray, list[int]]:
    """(R, len(cols) + len(optional)) numbers of the rows; required columns must be finite numbers, optional ones
    (None: absent) may be empty (NaN)."""
    values, line_nos = [], []
    for line_no, r in rows:
        try:
            vals = [float(r[c]) for c in cols]
            vals += [float(r[c]) if c is not None and c < len(r) and r[c].strip() else math.nan for c in optional]
        except (IndexError, ValueError):
            raise DlnetError(f"GPS file {path}: line {line_no}: expected numbers in columns {cols}, got {r}") from None
        if not all(math.isfinite(v) for v in vals[: len(cols)]):
            raise DlnetError(f"GPS file {path}: line {line_no}: NaN or infinite value")
        values.append(vals)
        line_nos.append(line_no)
    return np.asarray(values, dtype=np.float64).reshape(-1, len(cols) + len(optional)), line_nos


def _load_csv(path: Path, text: str) -> GpsTrack:
    header, rows = _csv_rows(path, text)
    ti, si = _pick(header, _TIME_KEYS), _pick(header, _SPEED_KEYS)
    la, lo = _pick(header, _LAT_KEYS), _pick(header, _LON_KEYS)
    has_pos = la is not None and lo is not None
    if ti is None or (si is None and not has_pos):
        raise DlnetError(
            f"GPS file {path}: CSV header must name 'time,speed' or 'time,lat,lon' columns, got {','.join(header)!r}"
        )
    cols = [ti] + ([si] if si is not None else []) + ([la, lo] if has_pos else [])
    opt = [_pick(header, _ALT_KEYS), _pick(header, _ACC_KEYS)] if has_pos else []
    arr, line_nos = _csv_values(path, rows, cols, opt)
    t = arr[:, 0]
    check_times(path, t, line_nos)
    fixes = None
    if has_pos:
        k = 2 if si is not None else 1
        fixes = make_fixes(path, t, arr[:, k], arr[:, k + 1], arr[:, k + 2], arr[:, k + 3])
    if si is not None:
        v = arr[:, 1]
        check_speeds(path, v, line_nos)
        return GpsTrack(t, v, "csv time,lat,lon,speed" if has_pos else "csv time,speed", str(path), fixes=fixes)
    tm, v = speeds_from_fixes(path, t, fixes.lat, fixes.lon)
    return GpsTrack(tm, v, "csv time,lat,lon", str(path), (float(t[0]), float(t[-1])), fixes=fixes)


def load_gps(path: str | Path, offset: float = 0.0) -> GpsTrack:
    """Read and validate a GPS file (CSV, GPX or NMEA; see the module docstring).

    Args:
        path: the file.
        offset: seconds added to every time (``--gps-offset``: aligns the file's clock with the video's).

    Raises:
        DlnetError: missing, unreadable, empty, malformed, non-monotonic times, negative speeds, lat/lon out of
            range, a non-finite offset.
    """
    if not math.isfinite(offset):
        raise DlnetError(f"--gps-offset must be a finite number of seconds, got {offset}")
    path = Path(path)
    text = read_text(path, "GPS file")
    stripped = text.lstrip()
    if not stripped:
        raise DlnetError(f"GPS file {path} is empty")
    if stripped.startswith("<"):
        track = load_gpx(path, text)
    elif stripped.startswith("$"):
        track = load_nmea(path, text)
    else:
        track = _load_csv(path, text)
    return track.shifted(offset) if offset else track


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
