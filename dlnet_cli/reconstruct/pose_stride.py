"""The pose stride of ``dlnet reconstruct`` (``--pose-stride auto|N``): which frames the trajectory chains.

The pose network and the photometric refinement were made for ~10 frames/s motion; at 30-60 frames/s a step
between neighbouring frames is a few centimetres, under the noise of both. The stream therefore chains *keyframes*
``0, N, 2N, ...`` (and the last frame): snippets ``(k - N, k, k + N)`` go to the pose network, steps ``k -> k + N``
are refined and scaled; every frame in between gets its pose interpolated between its two keyframes
(:func:`dlnet_cli.geometry.se3_numpy.interpolate_poses`: Slerp rotation, linear translation) and its keyframe's
scale, so the trajectory files still hold every frame, and depth maps, fusion and ``--every`` work on all frames.

``auto`` (the default) is ``max(1, floor(fps / 10 + 0.5))``: 1 up to 14 frames/s, 3 at 25 and 30, 6 at 60.
"""

from __future__ import annotations

import math
import time

import numpy as np

from dlnet_cli.errors import DlnetError
from dlnet_cli.geometry.se3_numpy import average_poses, interpolate_poses, invert_se3

AUTO = "auto"


def parse_pose_stride(text: str | int | None) -> int | None:
    """``--pose-stride``: ``"auto"`` (or None) -> None, ``"N"`` -> N (>= 1); anything else a one-line error."""
    if text is None or (isinstance(text, str) and text.strip().lower() == AUTO):
        return None
    try:
        n = int(str(text).strip())
    except ValueError:
        raise DlnetError(f"--pose-stride must be auto or a whole number >= 1, got {text!r}") from None
    if n < 1:
        raise DlnetError(f"--pose-stride must be auto or a whole number >= 1, got {n}")
    return n


def auto_pose_stride(fps: float) -> int:
    """``max(1, floor(fps / 10 + 0.5))``: the stride that brings ``fps`` frames/s near 10 steps/s.

    >>> [auto_pose_stride(f) for f in (10, 15, 24, 25, 30, 50, 60)]
    [1, 2, 2, 3, 3, 5, 6]
    """
    return max(1, int(math.floor(float(fps) / 10.0 + 0.5))) if math.isfinite(fps) and fps > 0 else 1


def resolve_pose_stride(stride: int | None, fps: float, frames: int | None = None) -> int:
    """The stride a stream uses: ``stride`` (None: :func:`auto_pose_stride` of ``fps``), lowered so that a source
    of ``frames`` frames still has 3 keyframes (the pose network's snippet needs 3)."""
    s = auto_pose_stride(fps) if stride is None else int(stride)
    if frames is not None and frames >= 3:
        s = min(s, max(1, (int(frames) - 1) // 2))
    return max(1, s)


def stride_summary(requested: int | None, used: int, fps: float) -> dict:
    """The ``pose_stride`` block of run.json."""
    return {"requested": AUTO if requested is None else requested, "used": used, "fps": fps,
            "steps_per_s": fps / used if used else None,
            "interpolation": "frames between keyframes: Slerp rotation, linear translation (SO(3) x R^3)"}


class KeyframeChain:
    """The keyframe pose chain of :class:`dlnet_cli.reconstruct.stream.FrameStream` (a mixin): the pose network's
    snippets of keyframes, their averaged steps, and the bookkeeping - ``keys`` (stream positions of the
    keyframes), ``stride``, ``steps`` / ``snippets`` / ``norms`` (by keyframe ordinal), ``scales`` (final per-frame
    scales) or, with ``by_length``, ``key_scales`` (final per-keyframe-step scales), and the chained
    ``key_poses``."""

    keys: list[int]
    stride: int
    by_length: bool
    n_loaded: int
    scales: list[float]
    key_scales: list[float]
    key_poses: dict[int, np.ndarray]
    steps: dict[int, np.ndarray]
    snippets: dict[int, np.ndarray]
    norms: dict[int, float]
    imgs: dict[int, np.ndarray]
    next_snippet: int
    next_step: int
    batch_size: int

    def snippet_poses(self) -> None:
        """Pose-network snippets for the keyframe centres whose two neighbour keyframes are loaded, in order, in
        batches (by keyframe ordinal; with stride 1 the ordinal is the position)."""
        keys, imgs = self.keys, self.imgs
        todo = list(range(max(1, self.next_snippet), len(keys) - 1))
        for chunk in (todo[i : i + self.batch_size] for i in range(0, len(todo), self.batch_size)):
            batch = np.stack([np.stack([imgs[keys[c - 1]], imgs[keys[c]], imgs[keys[c + 1]]]) for c in chunk])
            centres = [keys[c] for c in chunk]
            t0 = time.perf_counter()
            with self.gate.networks():
                if self.stride == 1:
                    out = self.pose_provider(batch, centres)
                else:
                    out = self.pose_provider(batch, centres, neighbours=[(keys[c - 1], keys[c + 1]) for c in chunk])
            self.stats.time_pose += time.perf_counter() - t0
            for c, T in zip(chunk, np.asarray(out, dtype=np.float64), strict=True):
                self.snippets[c] = T
                imgs.pop(keys[c - 1], None)  # keyframe c-1 is in no later snippet
            self.next_snippet = chunk[-1] + 1

    def average_steps(self, final: bool) -> None:
        """Keyframe steps ``j -> j+1`` whose estimates are all in, in order: the forward pose of snippet j and the
        inverted backward pose of snippet j+1, averaged (one of them at the ends of the stream)."""
        n_keys = len(self.keys)
        for j in range(self.next_step, n_keys - 1):
            need_next = j + 1 <= n_keys - 2 or not final  # snippet j+1 exists (or may still come)
            if need_next and j + 1 not in self.snippets:
                break
            if j >= 1 and j not in self.snippets:
                break
            self.next_step = j + 1
            est = []
            if j >= 1:
                est.append(self.snippets[j][1])
            if j + 1 in self.snippets:
                est.append(invert_se3(self.snippets[j + 1][0]))
            if est:
                self.steps[j] = self._refined(j, average_poses(est))
                self.norms[j] = float(np.linalg.norm(self.steps[j][:3, 3]))

    def _close_keys(self) -> None:
        """The last frame is the last keyframe (at the end of the stream); 3 keyframes at least."""
        if self.keys[-1] != self.n_loaded - 1:
            self.keys.append(self.n_loaded - 1)
        if len(self.keys) < 3:
            raise DlnetError(f"the input has {self.n_loaded} frames: too few for --pose-stride {self.stride} "
                             "(3 keyframes are needed)")

    def _key_index(self, j: int) -> int:
        """Ordinal of the keyframe at or before position j (the last frame is the last keyframe)."""
        i = j // self.stride
        return i + 1 if i + 1 < len(self.keys) and self.keys[i + 1] == j else i

    def _frame_scale(self, j: int) -> float | None:
        """Frame j's final scale (its keyframe step's with :attr:`by_length`); None while it is not final."""
        if not self.by_length:
            return self.scales[j] if j < len(self.scales) else None
        i = self._key_index(j)
        return self.key_scales[i] if i < len(self.key_scales) else None

    def _key_pose(self, i: int) -> np.ndarray | None:
        """Camera-to-world pose of keyframe i, chained from keyframe i-1 (None while its step or scale is not
        final). Consumes the step."""
        if i in self.key_poses:
            return self.key_poses[i]
        P = np.eye(4)
        if i > 0:
            prev, s = self._key_pose(i - 1), self._frame_scale(self.keys[i - 1])
            if prev is None or s is None or (i - 1) not in self.steps:
                return None
            rel = invert_se3(self.steps.pop(i - 1))  # T_{i-1,i}
            rel[:3, 3] *= s if math.isfinite(s) else 1.0
            P = prev @ rel
            self.snippets.pop(i - 1, None)
            self.norms.pop(i - 1, None)
        self.key_poses[i] = P
        return P

    def _frame_pose(self, j: int) -> np.ndarray | None:
        """Frame j's camera-to-world pose: its keyframe's, or interpolated between the two keyframes around it."""
        i = self._key_index(j)
        if i < len(self.keys) and self.keys[i] == j:
            return self._key_pose(i)
        if i + 1 >= len(self.keys):
            return None
        Pa, Pb = self._key_pose(i), self._key_pose(i + 1)
        if Pa is None or Pb is None:
            return None
        a, b = self.keys[i], self.keys[i + 1]
        return interpolate_poses(Pa, Pb, [(j - a) / (b - a)])[0]

