"""ENU <-> WGS84 <-> UTM (pyproj): round trips, a closed-form distance, the UTM zone on both hemispheres."""

from __future__ import annotations

import math

import numpy as np
from pyproj import Transformer

from dlnet_cli.geometry.geodesy import LocalTangentPlane


def test_enu_round_trip_and_meridian_arc():
    plane = LocalTangentPlane(48.137, 11.575, 520.0)
    enu = np.array([[0.0, 0.0, 0.0], [120.0, -35.0, 4.0], [-800.0, 1500.0, -20.0]])
    lat, lon, h = plane.to_geodetic(enu)
    assert np.abs(plane.to_enu(lat, lon, h) - enu).max() < 1e-6
    np.testing.assert_allclose([lat[0], lon[0], h[0]], [48.137, 11.575, 520.0], atol=1e-9)
    # 0.001 degree of latitude north at the origin's height h: (M + h) dphi, M = a (1 - e^2) / (1 - e^2 sin^2 phi)^1.5
    # the meridian's radius of curvature
    a, e2, phi = 6378137.0, 6.69437999014e-3, math.radians(48.137)
    M = a * (1 - e2) / (1 - e2 * math.sin(phi) ** 2) ** 1.5
    n = plane.to_enu(np.array([48.138]), np.array([11.575]))[0]
    assert abs(n[1] - (M + 520.0) * math.radians(0.001)) < 1e-3 and abs(n[0]) < 1e-6


def test_utm_zone_and_coordinates_match_pyproj():
    for lat, lon, epsg in [(48.137, 11.575, 32632), (-33.9, 18.4, 32734), (40.7, -74.0, 32618)]:
        plane = LocalTangentPlane(lat, lon, 10.0)
        assert plane.utm_crs().to_epsg() == epsg
        e, n = Transformer.from_crs("EPSG:4326", f"EPSG:{epsg}").transform(lat, lon)
        np.testing.assert_allclose(plane.to_utm(np.zeros((1, 3)))[0], [e, n, 10.0], atol=1e-6)
