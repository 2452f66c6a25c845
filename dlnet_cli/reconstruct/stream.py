"""The streaming core of ``dlnet depth`` and ``dlnet reconstruct``: frames -> depth / pose providers -> metric scale
-> camera trajectory, one finished :class:`FrameResult` at a time (:class:`FrameStream`, :func:`stream_frames`).

Providers (protocols in :mod:`dlnet_cli.inference.predictor`; tests inject ground truth with
:mod:`dlnet_cli.inference.providers` to check the geometry alone):

* a **depth provider** maps model-resolution frames ``(B, h, w, 3)`` uint8 and their stream positions to depth
  ``(B, h, w)`` float32 (relative units; 0 = invalid) - :class:`~dlnet_cli.inference.predictor.NetworkDepth` wraps a
  loaded model;
* a **pose provider** maps 3-frame snippets ``(B, 3, h, w, 3)`` uint8 (frames ``t-1, t, t+1``) and the centre
  positions ``t`` to ``(B, 2, 4, 4)``: ``[:, 0] = T_{t-1,t}`` (= T(t -> t-1), maps points of frame t into frame t-1)
  and ``[:, 1] = T_{t+1,t}`` - :class:`~dlnet_cli.inference.predictor.NetworkPose` wraps the pose network (batched,
  ``torch.inference_mode``).

How the snippet poses become a trajectory: the motion of step ``t -> t+1`` (``T_{t+1,t}``) has two estimates, the
forward pose of snippet ``t`` and the inverted backward pose of snippet ``t+1`` (``T_{t,t+1}^-1``); the step uses
their average (:func:`dlnet_cli.geometry.se3_numpy.average_poses`: rotation the chordal L2 mean, translation
the arithmetic mean). The first step (0 -> 1) only has snippet 1's backward pose and the last step (n-2 -> n-1) only
snippet n-2's forward pose, so every frame gets a pose from snippets of its own neighbourhood. Camera-to-world poses
chain ``P_{t+1} = P_t @ inv(T_{t+1,t})`` with the step's translation times the frame's scale ``s_t``; ``P_0 = I``
(world = first camera).

Pose stride (``pose_stride``, :mod:`dlnet_cli.reconstruct.pose_stride`): with a stride N > 1 all of the above runs
on the keyframes ``0, N, 2N, ...`` and the last frame (snippets of keyframes, steps between keyframes, their
refinement, road planes and, from step lengths, their scales; the scale window then counts keyframe steps); the
frames in between take their keyframe's scale and a pose interpolated between their two keyframes.

Streaming: frames are read in batches, each frame is kept only until its scale is final (the scale window's
look-ahead, ``window // 2`` frames, plus the snippet neighbours), so memory does not grow with the video length.
Scales come from :mod:`dlnet_cli.reconstruct.scale` (raw value per frame, then the running median). With
``prefetch`` (> 0), the batches are decoded and preprocessed in a background thread, ``prefetch`` batches ahead of
the networks (:class:`dlnet_cli.reconstruct.overlap.Prefetcher`); the results are the same. ``gate`` (a
:class:`~dlnet_cli.reconstruct.overlap.NetworkGate`) is closed around every network call.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from dlnet_cli.errors import DlnetError
from dlnet_cli.inference.predictor import DepthProvider, PoseProvider
from dlnet_cli.inference.preprocess import Preprocessor
from dlnet_cli.io.frames import Frame, FrameSource, batched
from dlnet_cli.io.gps import GpsTrack
from dlnet_cli.reconstruct.overlap import NetworkGate, Prefetcher
from dlnet_cli.reconstruct.pose_refiner import PoseRefiner, RefineOptions, View
from dlnet_cli.reconstruct.pose_stride import KeyframeChain, resolve_pose_stride
from dlnet_cli.reconstruct.scale import (
    LengthScaler,
    RoadEstimate,
    ScaleSmoother,
    gps_step_distance,
    ground_plane_raw_scale,
)


@dataclass
class ScaleConfig:
    """Scale source: ``mode`` "gps" (``track``), "road" (``camera_height`` m, needs K) or "none" (relative units);
    ``window`` frames of the running median; ``min_speed`` m/s below which GPS steps hold the scale. With "gps", a
    ``camera_height`` adds the road-plane scale beside it (a check, when the poses are refined)."""

    mode: str = "none"
    track: GpsTrack | None = None
    camera_height: float | None = None
    window: int = 9
    min_speed: float = 0.5
    coverage_checked: bool = False  # the GPS coverage warning is already in the run's warnings


class PreprocessorPerSize:
    """The :class:`Preprocessor` of each input size, for a folder of unrelated photos (``dlnet depth`` without
    intrinsics or a scale source): ``first`` serves frames of its size, every other size gets its own (built on first
    use, same model size, ``crop`` / ``no_crop`` as the command line), so each photo is processed as if it were
    alone."""

    def __init__(self, first: Preprocessor, crop: tuple[int, int, int, int] | None = None, no_crop: bool = False):
        self.first = first
        self._options = {"crop": crop, "no_crop": no_crop}
        self._by_size: dict[tuple[int, int], Preprocessor] = {first.in_size: first}

    def __call__(self, width: int, height: int) -> Preprocessor:
        """The preprocessor of ``width x height`` frames."""
        key = (int(width), int(height))
        pre = self._by_size.get(key)
        if pre is None:
            pre = self._by_size[key] = Preprocessor(key, self.first.out_size, None, **self._options)
        return pre


@dataclass
class FrameResult:
    """One finished frame: ``position`` in the stream, the input ``frame`` (with its RGB when kept), the model input
    ``rgb`` (h, w, 3) uint8, ``depth`` (h, w) float32 times ``scale``, the camera-to-world ``pose`` (4, 4) (None
    without a pose provider), ``raw_scale`` (the frame's unsmoothed value, None when it had none) and ``pre``, the
    preprocessor that made ``rgb`` (its ``uncrop`` brings ``depth`` back to the frame's resolution); ``road``, the
    frame's road-plane estimate (refined poses with a camera height; else None)."""

    position: int
    frame: Frame
    rgb: np.ndarray
    depth: np.ndarray
    scale: float
    raw_scale: float | None
    pose: np.ndarray | None
    pre: Preprocessor
    road: RoadEstimate | None = None
    sky: np.ndarray | None = None  # (h, w) bool sky mask of ``rgb``, set when the frame is fused (masks/sky.py)


@dataclass
class _Rec:
    """A loaded frame waiting for its scale (and its incoming step)."""

    frame: Frame
    rgb: np.ndarray
    depth: np.ndarray
    pre: Preprocessor
    raw: float | None = None


@dataclass
class StreamStats:
    """Frames emitted, positions without a valid scale, seconds spent in the providers, decoding (``time_read``),
    preprocessing and waiting for the next batch (``time_wait``: the networks' idle time; with prefetch, the part
    of decoding + preprocessing that the overlap did not hide), and the pose refiner of the run (None without)."""

    frames: int = 0
    scale_missing: list[int] = field(default_factory=list)
    time_depth: float = 0.0
    time_pose: float = 0.0
    time_read: float = 0.0
    time_preprocess: float = 0.0
    time_wait: float = 0.0
    refiner: PoseRefiner | None = None
    pose_stride: int = 1  # the stride the stream chained (pose_stride.py)


class FrameStream(KeyframeChain):
    """One streaming run (see the module docstring): :meth:`run` yields the finished frames of a source in order.

    State, by stream position: ``recs`` (loaded frames not yet emitted), ``imgs`` (model inputs still needed by a
    snippet), ``snippets`` (centre -> (2, 4, 4) snippet poses), ``steps`` (j -> averaged ``T_{j+1,j}``), ``scales``
    (final smoothed scales); ``pose`` is the last emitted camera-to-world pose.

    ``scale.mode == "gps"`` needs a pose provider; ``"road"`` needs ``pre.K``. ``pre`` may be a
    :class:`PreprocessorPerSize` (frames of any size); the road scale then uses its first preprocessor's K.

    ``refine`` (enabled, with a pose provider and K): every step is refined (:class:`PoseRefiner`, which also fits
    the road plane with a camera height); the scale then comes from step lengths (:class:`LengthScaler`: GPS
    distance, or the road plane's), and ``views`` keeps what a step still needs (frame j until step j is done).
    """

    def __init__(
        self,
        pre: Preprocessor | PreprocessorPerSize,
        depth_provider: DepthProvider,
        pose_provider: PoseProvider | None,
        scale: ScaleConfig,
        batch_size: int = 8,
        keep_input: bool = False,
        stats: StreamStats | None = None,
        refine: RefineOptions | None = None,
        prefetch: int = 0,
        gate: NetworkGate | None = None,
        pose_stride: int | None = 1,
        static: np.ndarray | None = None,
    ):
        self.static = static  # (h, w) bool model-resolution static region: no depth for refinement, road fits
        self.prefetch = prefetch
        self.pose_stride = pose_stride  # requested (None: auto from the source's fps); ``stride``: used
        self.gate = gate or NetworkGate(enabled=False)
        self.per_size = pre if isinstance(pre, PreprocessorPerSize) else None
        self.pre = pre.first if isinstance(pre, PreprocessorPerSize) else pre
        if scale.mode == "gps" and pose_provider is None:
            raise DlnetError("GPS scaling needs a pose network")
        if scale.mode == "road" and self.pre.K is None:
            raise DlnetError("flat-road scaling needs intrinsics (--intrinsics)")
        self.depth_provider = depth_provider
        self.pose_provider = pose_provider
        self.scale = scale
        self.batch_size = batch_size
        self.keep_input = keep_input
        self.stats = stats if stats is not None else StreamStats()
        self.K = self.pre.K.K if self.pre.K is not None else None
        use = refine is not None and refine.enabled and pose_provider is not None and self.K is not None
        self.refiner = PoseRefiner(self.K, refine, scale.camera_height) if use else None
        self.stats.refiner = self.refiner
        self.by_length = scale.mode == "gps" or (scale.mode == "road" and self.refiner is not None)
        window = scale.window if scale.mode != "none" else 1
        self.smoother = LengthScaler(window) if self.by_length else ScaleSmoother(window)
        self.n_raw = 0
        self.views: dict[int, View] = {}
        self.road: dict[int, RoadEstimate] = {}
        self.norms: dict[int, float] = {}
        self.recs: dict[int, _Rec] = {}
        self.imgs: dict[int, np.ndarray] = {}
        self.snippets: dict[int, np.ndarray] = {}
        self.steps: dict[int, np.ndarray] = {}
        self.scales: list[float] = []
        self.next_snippet = 1
        self.n_loaded = 0
        self.n_emitted = 0
        self.stride = 1
        self.keys: list[int] = []  # stream positions of the keyframes (every ``stride``-th frame, then the last)
        self.key_scales: list[float] = []  # final scales of the keyframe steps (by_length)
        self.key_poses: dict[int, np.ndarray] = {}  # keyframe ordinal -> camera-to-world pose
        self.next_step = 0

    def run(self, source: FrameSource) -> Iterator[FrameResult]:
        """Read ``source`` in batches and yield every frame once its scale (and incoming step) is final."""
        if self.pose_provider is not None:
            self.stride = resolve_pose_stride(self.pose_stride, source.fps, getattr(source, "num_frames", None))
            self.stats.pose_stride = self.stride
        batches = self.prepared(source)
        if self.prefetch > 0:
            batches = Prefetcher(batches, depth=self.prefetch, name="dlnet-read", gate=self.gate)
        try:
            t_wait = time.perf_counter()
            for batch, pres, model_in in batches:
                self.stats.time_wait += time.perf_counter() - t_wait
                self.load(batch, pres, model_in)
                yield from self.advance(final=False)
                t_wait = time.perf_counter()
        finally:
            batches.close()  # the prefetch thread is joined (or the generator closed) on every path
        if self.pose_provider is not None and self.n_loaded < 3:
            raise DlnetError(f"the input has {self.n_loaded} frame(s); at least 3 are needed for the pose network")
        if self.pose_provider is not None:
            self._close_keys()
        yield from self.advance(final=True)

    def _preprocessor(self, rgb: np.ndarray) -> Preprocessor:
        return self.pre if self.per_size is None else self.per_size(rgb.shape[1], rgb.shape[0])

    def prepared(self, source: FrameSource) -> Iterator[tuple[list[Frame], list[Preprocessor], np.ndarray]]:
        """Batches of ``source``: the frames, their preprocessors and the model inputs ``(B, h, w, 3)`` uint8 (run
        in the prefetch thread with ``prefetch``; it only touches the preprocessors)."""
        t_read = time.perf_counter()
        for batch in batched(iter(source), self.batch_size):
            t_pre = time.perf_counter()
            self.stats.time_read += t_pre - t_read
            pres = [self._preprocessor(f.rgb) for f in batch]
            model_in = np.stack([p(f.rgb) for p, f in zip(pres, batch, strict=True)])
            self.stats.time_preprocess += time.perf_counter() - t_pre
            yield batch, pres, model_in
            t_read = time.perf_counter()

    def load(self, batch: list[Frame], pres: list[Preprocessor], model_in: np.ndarray) -> None:
        """Predict the depth of a preprocessed batch of frames and keep them until they are emitted."""
        positions = list(range(self.n_loaded, self.n_loaded + len(batch)))
        t0 = time.perf_counter()
        with self.gate.networks():
            depth = np.asarray(self.depth_provider(model_in, positions), dtype=np.float32)
        self.stats.time_depth += time.perf_counter() - t0
        for p, f, im, d, pre in zip(positions, batch, model_in, depth, pres, strict=True):
            if self.pose_provider is not None and p % self.stride == 0:
                self.keys.append(p)
            if p > 0 and (p - 1) % self.stride:  # frame p-1 is no keyframe, and no longer the last frame
                self.views.pop(p - 1, None)
                self.imgs.pop(p - 1, None)
            if self.refiner is not None:
                self.views[p] = View(im, self._unstatic(d), f.rgb, pre)
            if not self.keep_input:
                f = Frame(f.index, f.time, f.name, np.zeros((0, 0, 3), np.uint8))
            self.recs[p] = _Rec(frame=f, rgb=im, depth=d, pre=pre)
            if self.pose_provider is not None:
                self.imgs[p] = im
        self.n_loaded += len(batch)

    def _unstatic(self, depth: np.ndarray) -> np.ndarray:
        """``depth`` with no depth (0) in the static region (for the refinement and the road fits)."""
        return depth if self.static is None else np.where(self.static, np.float32(0.0), depth)

    def advance(self, final: bool) -> Iterator[FrameResult]:
        """Everything the loaded frames allow (``final``: no more frames will come): snippet poses, steps, raw
        scales, then the frames that are done."""
        if self.pose_provider is not None:
            self.snippet_poses()
            self.average_steps(final)
        self.raw_scales(final)
        yield from self.emit()

    def _refined(self, j: int, T: np.ndarray) -> np.ndarray:
        """Step j after the pose refiner (as is without one); frame j's view is not needed any more."""
        if self.refiner is None:
            return T
        a, b = self.keys[j], self.keys[j + 1]
        dt = self.recs[b].frame.time - self.recs[a].frame.time if a in self.recs and b in self.recs else None
        T, road = self.refiner.step(j, self.views.pop(a), self.views[b], T, dt=dt)
        if road is not None:
            self.road[j] = road
        return T

    def raw_scale(self, j: int, final: bool) -> tuple[bool, float | None]:
        """``(known, value)`` of frame j's raw value: known once its inputs are in; value None when it has none.
        The value is a scale, or with :attr:`by_length` the metric length (m) of keyframe step j."""
        if self.scale.mode == "none":
            return True, 1.0
        if self.scale.mode == "road" and not self.by_length:
            return True, ground_plane_raw_scale(self._unstatic(self.recs[j].depth), self.K, self.scale.camera_height)
        if j in self.steps:
            r, nxt = self.recs[self.keys[j]], self.recs.get(self.keys[j + 1])
            if self.scale.mode == "road":
                est = self.road.get(j)
                return True, est.step_m if est is not None else None
            if nxt is None:
                return True, None
            dist, speed = gps_step_distance(self.scale.track, r.frame.time, nxt.frame.time)
            return True, dist if speed >= self.scale.min_speed and nxt.frame.time > r.frame.time else None
        if final and j == len(self.keys) - 1:
            return True, None  # the last frame has no forward step
        return False, None

    def raw_scales(self, final: bool) -> None:
        """Feed the raw values known so far (in order) to the smoother; collect the final smoothed scales (per
        frame in :attr:`scales`; with :attr:`by_length`, per keyframe step in :attr:`key_scales`)."""
        for j in range(self.n_raw, len(self.keys) if self.by_length else self.n_loaded):
            known, raw = self.raw_scale(j, final)
            if not known:
                break
            self.n_raw += 1
            if self.by_length:
                norm = self.norms.get(j)
                self.recs[self.keys[j]].raw = raw / norm if raw is not None and norm is not None and norm > 1e-6 \
                    else None
                self.key_scales.extend(self.smoother.push(raw, norm))
            else:
                self.recs[j].raw = raw
                self.scales.extend(self.smoother.push(raw))
        if final:
            (self.key_scales if self.by_length else self.scales).extend(self.smoother.finish())

    def emit(self) -> Iterator[FrameResult]:
        """Yield the frames whose scale is final and whose incoming step is known, chaining their poses."""
        with_pose = self.pose_provider is not None
        while self.n_emitted < self.n_loaded:
            j = self.n_emitted
            s = self._frame_scale(j)
            pose = self._frame_pose(j) if with_pose and s is not None else None
            if s is None or (with_pose and pose is None):
                break
            if not math.isfinite(s):
                self.stats.scale_missing.append(j)
                s = 1.0
            r = self.recs.pop(j)
            road = None
            if with_pose:
                i = self._key_index(j)
                road = self.road.pop(i, None) if self.keys[i] == j else None
                for old in [k for k in self.key_poses if k < i]:
                    del self.key_poses[old]
            yield FrameResult(position=j, frame=r.frame, rgb=r.rgb, depth=r.depth * np.float32(s), scale=s,
                              raw_scale=r.raw, pose=pose.copy() if with_pose else None, pre=r.pre, road=road)
            self.n_emitted += 1
            self.stats.frames += 1


def stream_frames(
    source: FrameSource,
    pre: Preprocessor | PreprocessorPerSize,
    depth_provider: DepthProvider,
    pose_provider: PoseProvider | None,
    scale: ScaleConfig,
    batch_size: int = 8,
    keep_input: bool = False,
    stats: StreamStats | None = None,
    refine: RefineOptions | None = None,
    prefetch: int = 0,
    gate: NetworkGate | None = None,
    pose_stride: int | None = 1,
    static: np.ndarray | None = None,
) -> Iterator[FrameResult]:
    """Run the providers over ``source`` and yield finished frames in order (:class:`FrameStream`).

    ``scale.mode == "gps"`` needs a pose provider; ``"road"`` needs ``pre.K``. ``stats`` collects timings (and the
    pose refiner). ``refine``: refine the pose network's steps (None: the network's poses as they are).
    ``prefetch``: batches decoded and preprocessed ahead in a background thread (0: none, all in this thread);
    ``gate``: closed around every network call (the helper threads pause). ``pose_stride``: chain every N-th frame
    (None: auto from the source's fps; :mod:`dlnet_cli.reconstruct.pose_stride`). ``static``: (h, w) bool
    model-resolution static region (:mod:`dlnet_cli.reconstruct.static_region`), left out of the refinement and
    the road-plane fits.
    """
    stream = FrameStream(pre, depth_provider, pose_provider, scale, batch_size, keep_input, stats, refine, prefetch,
                         gate, pose_stride, static)
    yield from stream.run(source)
