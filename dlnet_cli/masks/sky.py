"""The sky of one frame from classical cues, whatever the depth network learned (:func:`sky_mask`).

Sky is the smooth blue (blue over red) region, connected to the top border, above the horizon. Each cue alone
fails somewhere (a blue car, a blue-grey road, a blue facade), together they keep to the sky: the top-border
connection keeps out a blue car below trees, the horizon keeps out the road, the smoothness keeps out facades with
windows and trees with leaves. A white (overcast or overexposed) sky is left to the network's far-depth cut: bright
colourless smooth regions touching the top border are as often sunlit facades (KITTI's residential streets).
Fusion leaves the mask's pixels out of the cloud beside that cut (:func:`dlnet_cli.reconstruct.fusion.sky_depth`).

>>> import numpy as np
>>> img = np.zeros((40, 60, 3), np.uint8)
>>> img[:15] = (110, 160, 230)                    # a blue sky (RGB) over
>>> img[15:] = (90, 90, 90)                       # a grey road
>>> m = sky_mask(img, horizon_row=20)
>>> bool(m[:15].all()), bool(m[15:].any())
(True, False)
"""

from __future__ import annotations

import cv2
import numpy as np

#: smoothed Sobel gradient magnitude (0-255 images) below which a pixel counts as smooth
SMOOTH_GRADIENT = 24.0
#: blue sky: blue - red above this (0-255) and blue above :data:`MIN_BLUE` (a white facade in the shade is bluish:
#: blue - red 10-20)
BLUE_OVER_RED = 30
MIN_BLUE = 120
#: the band next to a skyline is grown back into where blue - red is above this
GROW_BLUE_OVER_RED = 15


def sky_mask(rgb: np.ndarray, horizon_row: float | None = None) -> np.ndarray:
    """Sky pixels of an RGB image.

    Args:
        rgb: (H, W, 3) uint8, RGB.
        horizon_row: image row of the horizon (pixels; rows below it are never sky), e.g. the principal point's
            ``cy`` for a level camera (None: the whole image may be sky).

    Returns:
        (H, W) bool, True = sky.
    """
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"sky_mask needs an (H, W, 3) uint8 image, got {rgb.shape} {rgb.dtype}")
    h, w = rgb.shape[:2]
    gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32)
    grad = cv2.magnitude(cv2.Sobel(gray, cv2.CV_32F, 1, 0, ksize=3), cv2.Sobel(gray, cv2.CV_32F, 0, 1, ksize=3))
    smooth = cv2.blur(grad, (5, 5)) < SMOOTH_GRADIENT
    r, b = rgb[..., 0].astype(np.int16), rgb[..., 2].astype(np.int16)
    blue = (b - r > BLUE_OVER_RED) & (b > MIN_BLUE)
    cand = smooth & blue
    if horizon_row is not None:
        cand[max(0, int(np.ceil(horizon_row))) :] = False
    n, labels = cv2.connectedComponents(cand.astype(np.uint8), connectivity=4)
    top = np.unique(labels[0][cand[0]])
    sky = np.isin(labels, top[top > 0])
    # wires, thin branches and compression noise inside the sky: closed; the band next to a skyline, which the
    # smoothed gradient marks as texture, grown back by colour (3 px); never below the horizon
    sky = cv2.morphologyEx(sky.astype(np.uint8), cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8))
    bluish = (b - r > GROW_BLUE_OVER_RED) & (b > MIN_BLUE)
    sky = sky.astype(bool) | (cv2.dilate(sky, np.ones((7, 7), np.uint8)).astype(bool) & bluish)
    if horizon_row is not None:
        sky[max(0, int(np.ceil(horizon_row))) :] = False
    return sky
