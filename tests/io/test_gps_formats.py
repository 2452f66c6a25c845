"""GPS positions from real-format files (gpxpy, pynmea2, CSV): GPX 1.1 / 1.0, an NMEA log of RMC + GGA + GST
sentences with correct checksums, a wrong checksum and no-fix sentences, CSV positions; offsets; bad input. The
files are generated here (no public test suite of the field licenses its logs for vendoring): the NMEA sentences
follow NMEA 0183 (checksum = XOR of the characters between ``$`` and ``*``), the GPX files the Topografix schemas."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dlnet_cli.errors import DlnetError
from dlnet_cli.io.gps import EARTH_RADIUS_M, KNOTS_TO_MPS, check_coverage, load_gps

DLAT = math.degrees(10.0 / EARTH_RADIUS_M)  # 10 m due north


def nmea(body: str) -> str:
    """``$body*hh`` with its NMEA 0183 checksum."""
    chk = 0
    for ch in body:
        chk ^= ord(ch)
    return f"${body}*{chk:02X}"


def ddmm(deg: float, width: int) -> str:
    d = int(abs(deg))
    return f"{d:0{width}d}{(abs(deg) - d) * 60:08.5f}"


def gga(hms: str, lat: float, lon: float, qual: int = 1, alt: float = 545.4, sep: float = 46.9, hdop: float = 0.9):
    return nmea(f"GNGGA,{hms},{ddmm(lat, 2)},N,{ddmm(lon, 3)},E,{qual},08,{hdop},{alt},M,{sep},M,,")


def rmc(hms: str, lat: float, lon: float, knots: float, status: str = "A", date: str = "311224"):
    return nmea(f"GPRMC,{hms},{status},{ddmm(lat, 2)},N,{ddmm(lon, 3)},E,{knots:.1f},084.4,{date},003.1,W")


def gst(hms: str, sd_lat: float, sd_lon: float):
    return nmea(f"GPGST,{hms},1.2,{sd_lat},{sd_lon},0.0,{sd_lat},{sd_lon},2.0")


def test_nmea_log_positions_heights_accuracy_checksums_and_no_fix(tmp_path):
    lat0, lon0 = 48.1173, 11.5167
    lines = []
    for i, hms in enumerate(["235958.00", "235959.00", "000000.00", "000001.00", "000002.00"]):
        lat = lat0 + i * DLAT
        date = "311224" if i < 2 else "010125"
        lines += [rmc(hms, lat, lon0, 19.4, date=date), gga(hms, lat, lon0, alt=500.0 + i), gst(hms, 1.5, 2.0)]
    lines[3] = lines[3][:-2] + ("00" if lines[3][-2:] != "00" else "11")  # epoch 1's RMC: wrong checksum
    lines[7] = gga("000000.00", lat0 + 2 * DLAT, lon0, qual=0)  # epoch 2's GGA: no fix (its RMC position stays)
    lines.insert(9, rmc("000000.50", lat0, lon0, 0.0, status="V"))  # no fix: skipped
    lines.insert(0, "$GPGSV,3,1,11,03,03,111,00,04,15,270,00,06,01,010,00,13,06,292,00*74")  # ignored
    p = tmp_path / "drive.nmea"
    p.write_text("\r\n".join(lines) + "\r\n")
    track = load_gps(p)
    assert track.fmt == "nmea rmc"
    fx = track.fixes
    np.testing.assert_allclose(fx.times, [0, 1, 2, 3, 4])  # over midnight
    np.testing.assert_allclose(fx.lat, lat0 + np.arange(5) * DLAT, atol=1e-6)  # 4-decimal minutes
    np.testing.assert_allclose(fx.alt, [546.9, 547.9, np.nan, 549.9, 550.9])  # altitude + geoid separation
    np.testing.assert_allclose(fx.accuracy, math.sqrt((1.5**2 + 2.0**2) / 2))  # GST sigmas
    np.testing.assert_allclose(track.times, [0, 2, 3, 4])  # speeds from the valid RMC sentences
    np.testing.assert_allclose(track.speeds, 19.4 * KNOTS_TO_MPS)
    assert track.utc0 == pytest.approx(1735689598.0)  # 2024-12-31T23:59:58Z


def test_nmea_gga_only_gives_speeds_from_positions(tmp_path):
    p = tmp_path / "gga.nmea"
    p.write_text("\n".join(gga(f"1200{i:02d}.00", 48.0 + i * DLAT, 11.0) for i in range(4)) + "\n")
    track = load_gps(p, offset=-2.0)
    assert track.fmt == "nmea gga" and track.utc0 is None
    np.testing.assert_allclose(track.speeds, 10.0, rtol=1e-2)  # 5-decimal minutes: 2 cm
    np.testing.assert_allclose(track.fixes.times, [-2, -1, 0, 1])
    assert track.span == (-2.0, 1.0)


GPX11 = ('<?xml version="1.0" encoding="UTF-8"?>\n<gpx version="1.1" creator="dlnet test" '
         'xmlns="http://www.topografix.com/GPX/1/1"><trk><name>drive</name><trkseg>{}</trkseg></trk></gpx>')


def test_gpx_11_positions_heights_hdop_and_offset(tmp_path):
    pts = "".join(f'<trkpt lat="{48.0 + i * DLAT!r}" lon="11.5"><ele>{500 + i}</ele>'
                  f"<time>2024-05-01T10:00:{i:02d}Z</time><hdop>1.{i}</hdop></trkpt>" for i in range(4))
    p = tmp_path / "drive.gpx"
    p.write_text(GPX11.format(pts))
    track = load_gps(p, offset=1.5)
    assert track.fmt == "gpx"
    np.testing.assert_allclose(track.speeds, 10.0, rtol=1e-6)
    np.testing.assert_allclose(track.fixes.times, [1.5, 2.5, 3.5, 4.5])
    np.testing.assert_allclose(track.fixes.alt, [500, 501, 502, 503])
    np.testing.assert_allclose(track.fixes.hdop, [1.0, 1.1, 1.2, 1.3])
    assert track.utc0 == pytest.approx(1714557600.0 - 1.5) and track.span == (1.5, 4.5)


def test_gpx_10_speed_elements(tmp_path):
    pts = "".join(f'<trkpt lat="{48.0 + i * DLAT!r}" lon="11.5"><time>2024-05-01T10:00:{i:02d}Z</time>'
                  f"<speed>{9 + i}</speed></trkpt>" for i in range(3))
    p = tmp_path / "v10.gpx"
    p.write_text(f'<?xml version="1.0"?><gpx version="1.0" xmlns="http://www.topografix.com/GPX/1/0"><trk><trkseg>'
                 f"{pts}</trkseg></trk></gpx>")
    track = load_gps(p)
    assert track.fmt == "gpx speed" and len(track.fixes) == 3
    np.testing.assert_allclose(track.speeds, [9, 10, 11])


def test_csv_positions_with_height_speed_and_accuracy(tmp_path):
    p = tmp_path / "gps.csv"
    p.write_text("time,lat,lon,alt,speed,accuracy\n" + "".join(
        f"{t},{48.0 + t * DLAT!r},11.5,{'' if t == 1 else 500},10,{'' if t == 2 else 4}\n" for t in range(4)))
    track = load_gps(p)
    assert track.fmt == "csv time,lat,lon,speed"
    np.testing.assert_allclose(track.speeds, 10.0)
    np.testing.assert_allclose(track.fixes.alt, [500, np.nan, 500, 500])
    np.testing.assert_allclose(track.fixes.accuracy, [4, 4, np.nan, 4])


@pytest.mark.parametrize(
    "name, text, match",
    [
        ("a.gpx", GPX11.format('<trkpt lat="91" lon="0"><time>2024-05-01T10:00:00Z</time></trkpt>'
                               '<trkpt lat="91" lon="0"><time>2024-05-01T10:00:01Z</time></trkpt>'), "out of range"),
        ("b.gpx", GPX11.format('<trkpt lat="1" lon="0"></trkpt>'), "lacks a valid lat, lon or time"),
        ("c.csv", "time,lat,lon\n0,1,200\n1,1,200\n", "out of range"),
        ("d.csv", "time,lat,lon,accuracy\n0,1,2,-1\n1,1,2,3\n", "accuracy is not positive"),
        ("e.nmea", rmc("120000.00", 48, 11, 5) + "\n" + nmea("GPRMC,12x,A") + "\n", "malformed"),
    ],
)
def test_bad_positions(tmp_path, name, text, match):
    p = tmp_path / name
    p.write_text(text)
    with pytest.raises(DlnetError, match=match):
        load_gps(p)


def test_offset_that_moves_the_track_off_the_video(tmp_path):
    p = tmp_path / "drive.gpx"
    p.write_text(GPX11.format("".join(f'<trkpt lat="{48 + i * DLAT!r}" lon="11"><time>2024-05-01T10:00:0{i}Z'
                                      "</time></trkpt>" for i in range(3))))
    assert check_coverage(load_gps(p), 0.0, 2.0) is None
    with pytest.raises(DlnetError, match="no overlap"):
        check_coverage(load_gps(p, offset=30.0), 0.0, 2.0)
    with pytest.raises(DlnetError, match="--gps-offset must be a finite"):
        load_gps(p, offset=math.nan)


def test_a_position_jump_does_not_become_a_speed_spike(tmp_path):
    rows = [(t, 48.0 + t * DLAT + (40.0 / 10.0 * DLAT if t == 6 else 0.0)) for t in range(15)]  # fix 6: 40 m off
    p = tmp_path / "jump.csv"
    p.write_text("time,lat,lon\n" + "".join(f"{t},{lat!r},11.5\n" for t, lat in rows))
    np.testing.assert_allclose(load_gps(p).speeds, 10.0, rtol=1e-6)  # median over 5 fix pairs
