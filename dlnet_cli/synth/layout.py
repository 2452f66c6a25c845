"""The road cross-section of a drive: lanes, curbs, sidewalks, lane markings and parking lanes.

Lateral offsets ``d`` are meters from the path (+ = right of the camera path); the camera drives in the right
lane of a two-lane road, so the left curb is farther away than the right one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Layout:
    lane: float  # lane width (m)
    d_right: float  # right curb lateral offset (m, + = right of the camera path)
    d_left: float  # left curb (negative)
    curb: float  # curb height (m)
    walk_right: float  # sidewalk widths (m)
    walk_left: float
    center_line: float  # lateral offset of the center line
    edge_lines: tuple[float, ...]
    dash_period: float
    dash_len: float
    line_width: float
    yellow_center: bool
    parking_right: bool
    parking_left: bool


def build_layout(rng: np.random.Generator) -> Layout:
    """A random road cross-section (draws from ``rng`` in a fixed order)."""
    lane = rng.uniform(3.0, 3.7)
    park_r, park_l = rng.random() < 0.7, rng.random() < 0.5
    d_right = lane / 2 + (rng.uniform(2.0, 2.5) if park_r else rng.uniform(0.3, 0.8))
    d_left = -1.5 * lane - (rng.uniform(2.0, 2.5) if park_l else rng.uniform(0.3, 0.8))
    return Layout(
        lane=lane,
        d_right=d_right,
        d_left=d_left,
        curb=rng.uniform(0.1, 0.18),
        walk_right=rng.uniform(2.0, 4.5),
        walk_left=rng.uniform(2.0, 4.5),
        center_line=-lane / 2,
        edge_lines=(lane / 2, -1.5 * lane),
        dash_period=rng.uniform(8.0, 14.0),
        dash_len=rng.uniform(2.5, 4.5),
        line_width=rng.uniform(0.1, 0.16),
        yellow_center=bool(rng.random() < 0.35),
        parking_right=park_r,
        parking_left=park_l,
    )
