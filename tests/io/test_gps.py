"""GPS parsing (CSV speed / lat-lon, GPX, NMEA), validation and coverage of the video."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dlnet_cli.errors import DlnetError
from dlnet_cli.io.gps import EARTH_RADIUS_M, KNOTS_TO_MPS, check_coverage, haversine, load_gps, speeds_at

# 10 m/s due north: latitude step per second
DLAT = math.degrees(10.0 / EARTH_RADIUS_M)


def test_csv_time_speed_and_interpolation(tmp_path):
    p = tmp_path / "gps.csv"
    p.write_text("time,speed\n0,0\n1,10\n2,10\n")
    track = load_gps(p)
    assert track.fmt == "csv time,speed"
    np.testing.assert_allclose(speeds_at(track, np.array([0.5, 1.5, 5.0])), [5.0, 10.0, 10.0])
    assert check_coverage(track, 0.0, 2.0) is None


def test_csv_lat_lon_haversine(tmp_path):
    p = tmp_path / "gps.csv"
    rows = "".join(f"{t},{48.0 + t * DLAT!r},11.5\n" for t in range(5))
    p.write_text("Time, Latitude, Longitude\n" + rows)
    track = load_gps(p)
    np.testing.assert_allclose(track.speeds, 10.0, rtol=1e-6)
    np.testing.assert_allclose(track.times, [0.5, 1.5, 2.5, 3.5])
    assert track.span == (0.0, 4.0)  # coverage is that of the fixes
    assert haversine(0.0, 0.0, 0.0, 1.0) == pytest.approx(2 * math.pi * EARTH_RADIUS_M / 360)


def test_gpx(tmp_path):
    pts = "".join(
        f'<trkpt lat="{48.0 + i * DLAT!r}" lon="11.5"><ele>500</ele><time>2024-05-01T10:00:{i:02d}Z</time></trkpt>'
        for i in range(4)
    )
    p = tmp_path / "drive.gpx"
    p.write_text(f'<?xml version="1.0"?><gpx xmlns="http://www.topografix.com/GPX/1/1"><trk><trkseg>{pts}'
                 "</trkseg></trk></gpx>")
    track = load_gps(p)
    assert track.fmt == "gpx"
    np.testing.assert_allclose(track.speeds, 10.0, rtol=1e-6)
    assert track.span == (0.0, 3.0)


def _rmc(hms: str, knots: float, status: str = "A", date: str = "010524") -> str:
    body = f"GPRMC,{hms},{status},4807.038,N,01131.000,E,{knots:.1f},084.4,{date},003.1,W"
    chk = 0
    for ch in body:
        chk ^= ord(ch)
    return f"${body}*{chk:02X}"


def _bad_checksum(sentence: str) -> str:
    return sentence[:-2] + ("00" if sentence[-2:] != "00" else "11")


def test_nmea_rmc_knots_checksum_and_midnight(tmp_path):
    lines = [
        "$GPGSA,A,3,04,05,,09,12,,,24,,,,,2.5,1.3,2.1*39",  # other sentences are ignored
        _rmc("235958.00", 10.0, date="010524"),
        _rmc("235959.00", 20.0, status="V", date="010524"),  # no fix: skipped
        _bad_checksum(_rmc("235959.50", 20.0, date="010524")),  # skipped
        _rmc("000000.00", 20.0, date="020524"),  # the next day
    ]
    p = tmp_path / "log.nmea"
    p.write_text("\n".join(lines) + "\n")
    track = load_gps(p)
    assert track.fmt == "nmea rmc"
    np.testing.assert_allclose(track.times, [0.0, 2.0])
    np.testing.assert_allclose(track.speeds, [10 * KNOTS_TO_MPS, 20 * KNOTS_TO_MPS])


@pytest.mark.parametrize(
    "text, match",
    [
        ("", "empty"),
        ("time,speed\n", "at least 2"),
        ("when,how\n0,1\n1,2\n", "header"),
        ("time,speed\n0,1\n1,abc\n", "line 3"),
        ("time,speed\n0,1\n2,1\n1,1\n", "not strictly increasing"),
        ("time,speed\n0,1\n0,1\n", "not strictly increasing"),
        ("time,speed\n0,1\n1,-3\n", "negative speed"),
        ("time,speed\n0,1\n1,nan\n", "NaN"),
        ("time,lat,lon\n0,95,0\n1,95.1,0\n", "out of range"),
        ("<gpx><trk><trkseg></trkseg></trk></gpx>", "no trkpt"),
        ("<gpx><trk>", "not valid GPX"),
        ("$GPGSV,1,2,3*00\n", "no \\$GPRMC"),
        ("$GPGGA,1,2,3*00\n", "no valid fixes"),  # a wrong checksum: skipped
    ],
)
def test_malformed(tmp_path, text, match):
    p = tmp_path / "gps.txt"
    p.write_text(text)
    with pytest.raises(DlnetError, match=match):
        load_gps(p)


def test_missing_and_binary(tmp_path):
    with pytest.raises(DlnetError, match="does not exist"):
        load_gps(tmp_path / "nope.csv")
    p = tmp_path / "bin.csv"
    p.write_bytes(b"\xff\xfe\x00\x81" * 10)
    with pytest.raises(DlnetError, match="not a text file"):
        load_gps(p)


def test_coverage(tmp_path):
    p = tmp_path / "gps.csv"
    p.write_text("time,speed\n10,5\n11,5\n")
    track = load_gps(p)
    with pytest.raises(DlnetError, match="no overlap"):
        check_coverage(track, 0.0, 2.0)
    warning = check_coverage(track, 9.5, 12.0)
    assert "9.50-10.00 s" in warning and "11.00-12.00 s" in warning
    assert check_coverage(load_gps(p, offset=-10.0), 0.0, 1.0) is None
