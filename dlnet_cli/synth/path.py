"""The road path (a gently curving center line, tabulated by arc length) and the camera poses along it.

World = first camera frame (x right, y down, z forward). The path lies in the ground plane: arc length ``s``
(meters, 0 at the first camera), lateral offset ``d`` (meters, + = right of the path) and heading ``theta``
(radians, 0 = +z, + = towards +x).
"""

from __future__ import annotations

import math

import numpy as np

from dlnet_cli.synth.constants import AHEAD, BEHIND

DS = 0.25  # path table resolution (m)


class RoadPath:
    """Path table over ``[-BEHIND - 20, length + AHEAD + 20]`` m of arc length, plus smooth camera wobble.

    Args:
        rng: consumed in a fixed order (curvature, then the yaw / pitch / roll noise).
        length: arc length (m) driven by the camera from the first to the last frame.
        turn_deg: an extra turn (degrees, + = right) spread over the middle 70 % of ``length`` as a raised-cosine
            curvature bump (0: the gentle path alone; the random stream is consumed the same either way).
    """

    def __init__(self, rng: np.random.Generator, length: float, turn_deg: float = 0.0) -> None:
        s = np.arange(-BEHIND - 20.0, length + AHEAD + 20.0 + DS, DS)
        kappa = np.zeros_like(s)
        amp = rng.uniform(0.2, 1.0) / 350.0  # |curvature| <= 1/350 m^-1: gentle
        for _ in range(2):
            lam = rng.uniform(120.0, 450.0)
            kappa += 0.5 * amp * np.sin(2 * np.pi * s / lam + rng.uniform(0, 2 * np.pi))
        i0 = int(np.argmin(np.abs(s)))
        s = s - s[i0]  # exact 0 on the grid
        if turn_deg:
            a, b = 0.15 * length, 0.85 * length
            bump = np.where((s >= a) & (s <= b), 1.0 - np.cos(2 * np.pi * (s - a) / max(b - a, 1e-9)), 0.0)
            kappa = kappa + math.radians(turn_deg) * bump / max(b - a, 1e-9)  # integrates to the turn

        def integrate(y: np.ndarray) -> np.ndarray:
            c = np.concatenate([[0.0], np.cumsum(0.5 * (y[1:] + y[:-1]) * np.diff(s))])
            return c - c[i0]

        theta = integrate(kappa)
        self._s0 = s[0]
        px, pz = integrate(np.sin(theta)), integrate(np.cos(theta))
        self._tab = np.stack([px, pz, np.sin(theta), np.cos(theta), theta], 1)  # (M, 5)
        self._dtab = np.diff(self._tab, axis=0)
        # smooth orientation noise (radians): sums of sinusoids, zero at t = 0 so that frame 0 is the world frame
        self._noise = []
        for amp_deg in (0.6, 0.45, 0.25):  # yaw, pitch, roll
            comps = [(rng.uniform(0.05, 0.7), rng.uniform(0, 2 * np.pi), rng.uniform(0.3, 1.0)) for _ in range(3)]
            norm = sum(c[2] for c in comps)
            self._noise.append((math.radians(amp_deg) / norm, comps))
        self._mount: tuple[float, float, tuple] | None = None  # set_mount: the v2 camera's offsets and wobble

    def set_mount(self, pitch: float, roll: float, wobble: tuple) -> None:
        """Add a static camera pitch / roll offset (rad) and smooth pitch / roll ``wobble`` (``Camera.wobble``:
        ``((scale, comps), (scale, comps))``) to :meth:`angles` (draws nothing: the v1 stream is unchanged)."""
        self._mount = (float(pitch), float(roll), tuple(wobble))

    def interp(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Path position x, z (m) and heading (rad) at arc length ``s`` (m), each ``(N,)``."""
        v = self.lerp(s)
        return v[:, 0], v[:, 1], v[:, 4]

    def lerp(self, s: np.ndarray) -> np.ndarray:
        """Rows ``x, z, sin(heading), cos(heading), heading`` of the path table at arc length ``s`` -> (N, 5)."""
        x = np.clip((s - self._s0) * (1.0 / DS), 0.0, len(self._tab) - 1.000001)
        i = x.astype(np.int64)
        return self._tab[i] + self._dtab[i] * (x - i)[:, None]

    def project(
        self, x: np.ndarray, z: np.ndarray, s: np.ndarray, iters: int = 3
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Curvilinear coordinates (arc length s, lateral d, heading) of ground points ``(x, z)`` (Newton steps
        from the guess ``s``)."""
        for _ in range(iters):
            v = self.lerp(s)
            s = s + (x - v[:, 0]) * v[:, 2] + (z - v[:, 1]) * v[:, 3]
        v = self.lerp(s)
        d = (x - v[:, 0]) * v[:, 3] - (z - v[:, 1]) * v[:, 2]
        return s, d, v[:, 4]

    def place(self, s: float, d: float) -> tuple[float, float, float]:
        """World ``x, z`` (m) of the ground point at arc length ``s`` and lateral offset ``d``, and the heading."""
        px, pz, th = self.interp(np.array([s]))
        th = float(th[0])
        return float(px[0]) + d * math.cos(th), float(pz[0]) - d * math.sin(th), th

    def angles(self, t: float) -> tuple[float, float, float]:
        """Camera yaw, pitch, roll (rad) at time ``t`` (s): the v1 noise (all zero at ``t = 0``), plus the static
        offsets and wobble of :meth:`set_mount` when set (then not zero at ``t = 0``)."""
        out = []
        for scale, comps in self._noise:
            out.append(scale * sum(a * (math.sin(2 * np.pi * f * t + p) - math.sin(p)) for f, p, a in comps))
        if self._mount is not None:
            pitch, roll, wobble = self._mount
            extra = [scale * sum(a * math.sin(2 * np.pi * f * t + p) for f, p, a in comps) for scale, comps in wobble]
            out[1] += pitch + (extra[0] if extra else 0.0)
            out[2] += roll + (extra[1] if len(extra) > 1 else 0.0)
        return out[0], out[1], out[2]

    def camera_pose(self, s: float, t: float) -> np.ndarray:
        """Camera-to-world ``(4, 4)`` of the camera at arc length ``s`` (m) and time ``t`` (s), on the path."""
        px, pz, th = self.interp(np.array([s]))
        yaw, pitch, roll = self.angles(t)
        yaw += float(th[0])
        cy, sy, cp, sp, cr, sr = (
            math.cos(yaw),
            math.sin(yaw),
            math.cos(pitch),
            math.sin(pitch),
            math.cos(roll),
            math.sin(roll),
        )
        Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
        Rx = np.array([[1, 0, 0], [0, cp, -sp], [0, sp, cp]])
        Rz = np.array([[cr, -sr, 0], [sr, cr, 0], [0, 0, 1]])
        T = np.eye(4)
        T[:3, :3] = Ry @ Rx @ Rz
        T[0, 3], T[2, 3] = float(px[0]), float(pz[0])
        return T
