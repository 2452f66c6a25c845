"""GPX (through ``gpxpy``) and NMEA 0183 (through ``pynmea2``) GPS logs -> :class:`~dlnet_cli.io.gps_track.GpsTrack`
with speeds and position fixes. Times start at 0 at the first fix (:attr:`GpsTrack.utc0` keeps the absolute time).

* **GPX**: every ``<trkpt lat= lon=>`` of every track and segment, with ``<time>`` (required), ``<ele>`` (height,
  m) and ``<hdop>``; speeds from a ``<speed>`` (m/s; GPX 1.0, or a ``speed`` extension) when every point has one,
  else from haversine distances.
* **NMEA**: ``RMC`` (any talker: GP, GN, GL, GA) for speed over ground (knots) and positions (status ``A``),
  ``GGA`` for positions with fix quality (> 0), height (altitude + geoid separation: ellipsoidal) and HDOP,
  ``GST`` for the fix's stated accuracy (the latitude / longitude error sigmas). Sentences of one epoch (same UTC
  time) are merged; a GGA position wins over the RMC one. Sentences with a wrong ``*hh`` checksum, RMC with status
  ``V`` and GGA with quality 0 (no fix) are skipped; time of day is unwrapped over midnight. Without any valid RMC,
  speeds come from the positions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dlnet_cli.errors import DlnetError
from dlnet_cli.io.gps_track import (
    KNOTS_TO_MPS,
    GpsTrack,
    check_speeds,
    check_times,
    make_fixes,
    speeds_from_fixes,
)


def _gpx_speed(point) -> float:
    """A GPX point's speed (m/s): GPX 1.0 ``<speed>``, else an extension element named ``speed``; NaN if none."""
    if point.speed is not None:
        return float(point.speed)
    for ext in point.extensions or []:
        for el in ext.iter():
            if el.tag.rsplit("}", 1)[-1].lower() == "speed" and el.text:
                return float(el.text)
    return math.nan


def load_gpx(path: Path, text: str) -> GpsTrack:
    """Read a GPX file's track points (see the module docstring)."""
    import gpxpy
    import gpxpy.gpx

    try:
        gpx = gpxpy.parse(text)
    except (gpxpy.gpx.GPXException, ValueError) as exc:
        raise DlnetError(f"GPS file {path}: not valid GPX/XML ({str(exc).splitlines()[0]})") from None
    points = [p for trk in gpx.tracks for seg in trk.segments for p in seg.points]
    if not points:
        raise DlnetError(f"GPS file {path}: GPX holds no trkpt points")
    if any(p.time is None or p.latitude is None or p.longitude is None for p in points):
        raise DlnetError(f"GPS file {path}: a trkpt lacks a valid lat, lon or time")
    utc = np.array([p.time.timestamp() for p in points])
    t = utc - utc[0]
    nan = math.nan
    fixes = make_fixes(path, t, np.array([p.latitude for p in points]), np.array([p.longitude for p in points]),
                       np.array([p.elevation if p.elevation is not None else nan for p in points]), None,
                       np.array([p.horizontal_dilution if p.horizontal_dilution is not None else nan for p in points]))
    va = np.array([_gpx_speed(p) for p in points])
    if np.all(np.isfinite(va)):
        check_speeds(path, va)
        return GpsTrack(t, va, "gpx speed", str(path), fixes=fixes, utc0=float(utc[0]))
    tm, v = speeds_from_fixes(path, t, fixes.lat, fixes.lon)
    return GpsTrack(tm, v, "gpx", str(path), (float(t[0]), float(t[-1])), fixes=fixes, utc0=float(utc[0]))


@dataclass
class _Epoch:
    """The sentences of one NMEA epoch: UTC time of day (s), the RMC date (POSIX s of 00:00, None), the RMC
    position + speed (m/s), the GGA position + height + HDOP, the GST accuracy (m)."""

    tod: float
    date: float | None = None
    rmc: tuple[float, float, float] | None = None
    gga: tuple[float, float, float, float] | None = None
    accuracy: float = math.nan


def _tod(ts) -> float:
    return ts.hour * 3600 + ts.minute * 60 + ts.second + ts.microsecond * 1e-6


def _num(text) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):
        return math.nan


def _add_sentence(msg, epochs: list[_Epoch]) -> None:
    """Merge one parsed RMC / GGA / GST sentence into the epoch of its time (a new one when the time changes)."""
    kind = msg.sentence_type
    if msg.timestamp is None:
        return
    tod = _tod(msg.timestamp)
    if not epochs or epochs[-1].tod != tod:
        epochs.append(_Epoch(tod))
    ep = epochs[-1]
    if kind == "RMC" and msg.status == "A":
        if msg.datestamp is not None:
            ep.date = float(np.datetime64(msg.datestamp.isoformat(), "s").astype(np.int64))
        knots = msg.spd_over_grnd if msg.spd_over_grnd is not None else 0.0
        ep.rmc = (msg.latitude, msg.longitude, float(knots) * KNOTS_TO_MPS)
    elif kind == "GGA" and msg.gps_qual:
        alt = _num(msg.altitude) + (_num(msg.geo_sep) if msg.geo_sep not in (None, "") else 0.0)
        ep.gga = (msg.latitude, msg.longitude, alt, _num(msg.horizontal_dil))
    elif kind == "GST":
        a, b = _num(msg.std_dev_latitude), _num(msg.std_dev_longitude)
        ep.accuracy = math.sqrt(0.5 * (a * a + b * b)) if a > 0 and b > 0 else math.nan


def _parse_nmea(path: Path, text: str) -> tuple[list[_Epoch], int]:
    """The epochs of an NMEA log and the number of RMC / GGA sentences seen (valid or not)."""
    import pynmea2

    epochs: list[_Epoch] = []
    seen = 0
    for line_no, line in enumerate(text.splitlines(), start=1):
        line = line.strip()
        kind = line[3:6] if line.startswith("$") else ""
        if kind not in ("RMC", "GGA", "GST"):
            continue
        seen += kind != "GST"
        try:
            msg = pynmea2.parse(line)
        except pynmea2.ChecksumError:
            continue  # corrupt sentence: skip
        except pynmea2.ParseError:
            raise DlnetError(f"GPS file {path}: line {line_no}: malformed {kind} sentence") from None
        try:
            _add_sentence(msg, epochs)
        except (AttributeError, TypeError, ValueError):
            raise DlnetError(f"GPS file {path}: line {line_no}: malformed time, date, position or speed field") \
                from None
    return [e for e in epochs if e.rmc is not None or e.gga is not None], seen


def _epoch_times(epochs: list[_Epoch]) -> np.ndarray:
    """Seconds of each epoch: time of day unwrapped over midnight (a step back of more than 12 h is a new day)."""
    day, prev, out = 0.0, None, []
    for e in epochs:
        if prev is not None and e.tod < prev - 43200:
            day += 86400.0
        out.append(day + e.tod)
        prev = e.tod
    return np.asarray(out, np.float64)


def load_nmea(path: Path, text: str) -> GpsTrack:
    """Read an NMEA log's RMC / GGA / GST sentences (see the module docstring)."""
    epochs, seen = _parse_nmea(path, text)
    if not seen:
        raise DlnetError(f"GPS file {path}: no $GPRMC or $GPGGA sentences found")
    if not epochs:
        raise DlnetError(f"GPS file {path}: no valid fixes (RMC status A, GGA quality > 0) among {seen} sentences")
    t_all = _epoch_times(epochs)
    t0 = float(t_all[0])
    first_date = next((e.date for e in epochs if e.date is not None), None)
    utc0 = first_date + t0 if first_date is not None else None
    pos = [(e.gga[0], e.gga[1], e.gga[2], e.gga[3]) if e.gga else (e.rmc[0], e.rmc[1], math.nan, math.nan)
           for e in epochs]
    p = np.asarray(pos, np.float64).reshape(-1, 4)
    t = t_all - t0
    fixes = make_fixes(path, t, p[:, 0], p[:, 1], p[:, 2], np.array([e.accuracy for e in epochs]), p[:, 3]) \
        if len(t) >= 2 else None
    rmc = [i for i, e in enumerate(epochs) if e.rmc is not None]
    if len(rmc) >= 2 or fixes is None:
        ts = t[rmc]
        v = np.array([epochs[i].rmc[2] for i in rmc])
        check_times(path, ts)
        check_speeds(path, v)
        return GpsTrack(ts, v, "nmea rmc", str(path), fixes=fixes, utc0=utc0)
    tm, v = speeds_from_fixes(path, t, fixes.lat, fixes.lon)
    return GpsTrack(tm, v, "nmea gga", str(path), (float(t[0]), float(t[-1])), fixes=fixes, utc0=utc0)
