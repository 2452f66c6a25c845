"""WGS84 geodetic coordinates <-> a local east-north-up (ENU) frame <-> UTM, through ``pyproj`` (PROJ pipelines).

:class:`LocalTangentPlane` is the ENU frame tangent to the WGS84 ellipsoid at an origin (degrees, meters): x east,
y north, z up, meters (PROJ ``cart`` + ``topocentric``). Its :meth:`~LocalTangentPlane.utm_crs` is the UTM zone of
the origin (pyproj's database), the projected CRS georeferenced clouds are written in.
"""

from __future__ import annotations

import numpy as np


class LocalTangentPlane:
    """ENU frame at ``lat0``, ``lon0`` (degrees), ``h0`` (m, ellipsoidal or as the GPS file gives heights)."""

    def __init__(self, lat0: float, lon0: float, h0: float = 0.0):
        from pyproj import Transformer

        self.lat0, self.lon0, self.h0 = float(lat0), float(lon0), float(h0)
        self._topo = f"+proj=topocentric +ellps=WGS84 +lat_0={self.lat0!r} +lon_0={self.lon0!r} +h_0={self.h0!r}"
        self.pipeline = ("+proj=pipeline +step +proj=axisswap +order=2,1 +step +proj=unitconvert +xy_in=deg "
                         f"+xy_out=rad +step +proj=cart +ellps=WGS84 +step {self._topo}")
        self._enu = Transformer.from_pipeline(self.pipeline)
        self._utm = None

    def to_enu(self, lat: np.ndarray, lon: np.ndarray, h: np.ndarray | None = None) -> np.ndarray:
        """(M,) degrees, (M,) degrees, (M,) m (None: the origin's height) -> (M, 3) ENU meters."""
        lat = np.asarray(lat, np.float64)
        h = np.full(lat.shape, self.h0) if h is None else np.asarray(h, np.float64)
        e, n, u = self._enu.transform(lat, np.asarray(lon, np.float64), h)
        return np.stack([e, n, u], axis=-1)

    def to_geodetic(self, enu: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(M, 3) ENU meters -> latitude (M,), longitude (M,) degrees and height (M,) m."""
        enu = np.asarray(enu, np.float64).reshape(-1, 3)
        lat, lon, h = self._enu.transform(enu[:, 0], enu[:, 1], enu[:, 2], direction="INVERSE")
        return np.asarray(lat), np.asarray(lon), np.asarray(h)

    def utm_crs(self):
        """The WGS84 UTM zone of the origin (a ``pyproj.CRS``, e.g. EPSG:32632)."""
        from pyproj import CRS
        from pyproj.aoi import AreaOfInterest
        from pyproj.database import query_utm_crs_info

        aoi = AreaOfInterest(self.lon0, self.lat0, self.lon0, self.lat0)
        info = query_utm_crs_info(datum_name="WGS 84", area_of_interest=aoi)
        return CRS.from_epsg(int(info[0].code))

    def to_utm(self, enu: np.ndarray) -> np.ndarray:
        """(M, 3) ENU meters -> (M, 3) UTM easting, northing (m, :meth:`utm_crs`) and height (m, as :meth:`to_geodetic`
        gives it)."""
        from pyproj import Transformer

        if self._utm is None:
            self._utm = Transformer.from_crs("EPSG:4326", self.utm_crs())
        lat, lon, h = self.to_geodetic(enu)
        e, n = self._utm.transform(lat, lon)
        return np.stack([np.asarray(e), np.asarray(n), h], axis=-1)
