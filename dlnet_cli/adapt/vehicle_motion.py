"""Translation directions of a camera on a car: its forward axis, turned by half of each step's rotation.

A car does not slide sideways: over a short step along an arc the chord leaves the start camera along the car's
forward axis ``f`` (fixed in the camera, up to the mounting) turned by half the step's rotation. So where a video
follows that model, the direction of each step is ``Q^(1/2) f`` (Q: the step's rotation, from the end camera into the
start camera), which has the two-view rotation's accuracy (0.04 degrees a frame on the KITTI turn) instead of the
two-view direction's (about a degree, and several where traffic fills the view). ``f`` is the normalised median of
the two-view directions turned back by half their step's rotation; the model is used only when those agree with
it: median deviation at most ``max_deviation_deg`` over at least ``min_sides`` kept sides (a hand-held camera
slides, and is left as it is).

Chosen on synthetic training drives (seeds 30, 32, 33, their adapted networks' trajectories with the directions
replaced, Sim(3) ATE): 0.884 -> 0.720, 0.0995 -> 0.096, 0.374 -> 0.362; median deviation 0.3-1.3 degrees. Through
the refit, with the chord-ratio step lengths (:mod:`~dlnet_cli.adapt.step_lengths`), seed 30 went 1.068 -> 0.703 and
seed 33 0.152 -> 0.138 (on seed 30 the two-view directions are 7 degrees off the GT, mean).

Records are the two-view snippet records of :mod:`~dlnet_cli.adapt.track_poses` ((2, 13): ``[ok, R, t]``, rows
prev, next; ``X_s = R X_t + t``).
"""

from __future__ import annotations

import cv2
import numpy as np

from dlnet_cli.adapt.track_poses import side_step

MAX_DEVIATION_DEG = 3.0
MIN_SIDES = 10


def _half(Q: np.ndarray) -> np.ndarray:
    """The rotation half-way from the identity to Q (3, 3)."""
    return cv2.Rodrigues(0.5 * cv2.Rodrigues(np.asarray(Q, np.float64))[0])[0]


def vehicle_directions(
    records: dict[int, np.ndarray], max_deviation_deg: float = MAX_DEVIATION_DEG, min_sides: int = MIN_SIDES
) -> tuple[dict[int, np.ndarray], dict]:
    """``records`` with each kept side's translation replaced by the car model's direction (see the module doc)
    where the video follows the model, else unchanged; and a record for run.json (forward axis, median deviation in
    degrees, whether the model was used)."""
    sides = [(i, s) for i, r in records.items() for s in (0, 1) if r[s, 0] > 0.5]
    if len(sides) < min_sides:
        return records, {"used": False, "reason": f"{len(sides)} two-view sides (< {min_sides})"}
    steps = {k: side_step(records[k[0]][k[1], 1:10].reshape(3, 3).astype(np.float64),
                      records[k[0]][k[1], 10:13].astype(np.float64), k[1]) for k in sides}
    back = np.array([_half(Q).T @ c for Q, c in steps.values()])
    f = np.median(back, axis=0)
    f /= np.linalg.norm(f)
    deviation = float(np.median(np.degrees(np.arccos(np.clip(back @ f, -1.0, 1.0)))))
    rec = {"forward": [round(float(v), 4) for v in f], "deviation_median_deg": round(deviation, 3)}
    if deviation > max_deviation_deg:
        return records, {**rec, "used": False, "reason": f"the two-view directions are {deviation:.2f} deg off the "
                         f"car model (> {max_deviation_deg:g}): the camera is not on a car"}
    out = {i: r.copy() for i, r in records.items()}
    for (i, s), (Q, _) in steps.items():
        c = _half(Q) @ f
        R = out[i][s, 1:10].reshape(3, 3).astype(np.float64)
        out[i][s, 10:13] = -R @ c if s == 1 else c
    return out, {**rec, "used": True, "sides": len(sides)}
