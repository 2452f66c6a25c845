"""TODO docstring."""

from __future__ import annotations

import numpy as np
import pytest

from dlnet_cli.errors import DlnetError
from dlnet_cli.geometry.camera import Intrinsics
from dlnet_cli.inference.preprocess import undistort_maps


def test_undistort_maps_invert_distortion() -> None:
    import cv2

    intr = Intrinsics(300.0, 300.0, 160.0, 120.0, 320, 240, (-0.25, 0.05, 0.001, -0.001, 0.0))
    map1, map2, new = undistort_maps(intr)
    assert map1.shape == (240, 320, 2) and map2.shape == (240, 320) and new.dist is None and new.size == (320, 240)
    # a pixel of the undistorted image, mapped through the maps, lands where OpenCV's distortion model puts it
    u, v = 60, 200
    mapx, _ = cv2.convertMaps(map1, map2, cv2.CV_32FC1)
    fx, fy, cx, cy = new.fx, new.fy, new.cx, new.cy
    ray = np.array([[[(u - cx) / fx, (v - cy) / fy, 1.0]]])
    distorted, _ = cv2.projectPoints(ray, np.zeros(3), np.zeros(3), intr.K, np.asarray(intr.dist))
    assert mapx[v, u] == pytest.approx(distorted[0, 0, 0], abs=0.05)
    with pytest.raises(DlnetError):
        undistort_maps(Intrinsics(300, 300, 160, 120, dist=(0.1, 0, 0, 0)))
