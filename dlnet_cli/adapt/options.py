"""The knobs of an adaptation run (:class:`AdaptOptions`) and their checks (one-line :class:`DlnetError`)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from dlnet_cli.errors import DlnetError

DEFAULT_MINUTES = 5.0
# replay drives: training seeds (< 900, far from the evaluation seeds >= 1000) and their speeds (m/s), so that the
# pose network keeps seeing several step lengths
REPLAY_SEEDS = (101, 202, 303, 404)
REPLAY_SPEEDS = (6.0, 9.0, 12.0, 15.0)
MAX_REPLAY_SEED = 899


@dataclass(frozen=True)
class AdaptOptions:
    """How ``dlnet adapt`` fine-tunes the networks on one video.

    Attributes:
        minutes: wall-clock budget of the optimisation (minutes; the guard and the writing come on top).
        max_steps: stop after this many steps as well (tests; None = the time budget only).
        video_per_batch / replay_per_batch: snippets of the video and of the replay drives in every batch.
        lr: Adam learning rate.
        warmup_steps: the learning rates rise linearly over this many first steps (0 = off).
        pose_lr: the pose network's learning rate as a multiple of ``lr``.
        depth_supervision: weight of the scale-invariant log loss on the replay samples (the video has no GT).
        frozen_mask: leave out of the photometric loss the pixels that the starting networks' auto-mask drops
            (still in the image while the camera moves: cars driving with the camera), for the whole run.
        outlier_mask: K of the trainer's residual mask (pixels whose minimum reprojection error exceeds K x the
            image's median are ignored: moving objects); 0 = off.
        sparse_depth: weight of the robust scale-invariant loss of the depth network against the sparse depth
            triangulated from the video's feature tracks (:mod:`~dlnet_cli.train.tracks`); 0 = off.
        pose_geometry: weight of the loss of the pose network's rotation and translation direction against the
            two-view geometry of the video's feature tracks (:mod:`~dlnet_cli.adapt.track_poses`), used when the
            pose head was fitted to them; 0 = off (no two-view poses: no pose-head fit either).
        pose_head: with two-view poses, fit the pose network's last layer to them (and the GPS steps) in closed
            form before the first step (:mod:`~dlnet_cli.adapt.pose_head`).
        pose_refit: with two-view poses, fit that layer again after the last step (when the guard kept the
            adapted networks), on every snippet the trajectory uses (:mod:`~dlnet_cli.adapt.pose_refit`).
        l2sp: weight of the L2-SP pull ``sum (theta - theta_0)^2`` towards the starting weights; 0 = off.
        velocity: weight of the GPS velocity loss ``|‖t‖ - v dt|`` (meters) with ``--gps``; 0 = off.
        min_motion: photometric motion test: a snippet needs ``mean|I_t - I_n| / mean|grad I_t|`` (about the mean
            image motion in pixels at half the network resolution) above this for both neighbours.
        min_speed: with GPS: a snippet needs this speed (m/s) at its middle frame.
        target_motion / max_stride: a snippet takes its neighbours k base strides away, the smallest k <=
            ``max_stride`` whose motion reaches ``target_motion``, else the k of the largest motion.
        holdout_frac / holdout_min / holdout_max: how many moving snippets the guard holds out (never trained on).
        guard_margin: keep the adapted weights only if the held-out photometric error fell by more than this
            fraction (0 = any decrease).
        forget_tolerance: ... and if the median-scaled AbsRel on a held-out synthetic drive (GT depth, seed
            ``guard_seed``, never trained on) rose by at most this fraction (what the networks knew; inf = off).
        guard_seed / guard_frames: that drive (seed < 900, v1 street, 9 m/s).
        replay_seeds / replay_speeds / replay_frames: the synthetic replay drives (seeds < 900).
        max_snippets: at most this many snippets of a long video (evenly spaced; bounds the memory).
        seed: data order, augmentation and auto-mask noise.
    """

    minutes: float = DEFAULT_MINUTES
    max_steps: int | None = None
    video_per_batch: int = 4
    replay_per_batch: int = 2
    lr: float = 1e-4
    pose_lr: float = 1.0
    warmup_steps: int = 20
    depth_supervision: float = 0.3
    frozen_mask: bool = True
    outlier_mask: float = 3.0
    sparse_depth: float = 0.05
    pose_geometry: float = 1.0
    pose_head: bool = True
    pose_refit: bool = True
    l2sp: float = 0.0
    velocity: float = 0.2
    min_motion: float = 0.1
    min_speed: float = 0.5
    target_motion: float = 0.1
    max_stride: int = 3
    holdout_frac: float = 0.05
    holdout_min: int = 3
    holdout_max: int = 12
    guard_margin: float = 0.0
    forget_tolerance: float = 0.25
    guard_seed: int = 777
    guard_frames: int = 16
    replay_seeds: tuple[int, ...] = REPLAY_SEEDS
    replay_speeds: tuple[float, ...] = REPLAY_SPEEDS
    replay_frames: int = 30
    max_snippets: int = 300
    seed: int = 0

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["replay_seeds"], d["replay_speeds"] = list(self.replay_seeds), list(self.replay_speeds)
        return d

    def replace(self, **changes: Any) -> AdaptOptions:
        return dataclasses.replace(self, **changes)

    def check(self) -> AdaptOptions:
        """Raise DlnetError on an option out of range; return self."""
        check_minutes(self.minutes)
        if self.max_steps is not None and self.max_steps < 1:
            raise DlnetError(f"adaptation max_steps must be >= 1, got {self.max_steps}")
        if self.video_per_batch < 1 or self.replay_per_batch < 0:
            raise DlnetError("adaptation needs >= 1 video snippet and >= 0 replay snippets per batch")
        for name, label in (("lr", "learning rate"), ("pose_lr", "pose learning rate multiple")):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise DlnetError(f"adaptation {label} must be positive, got {v}")
        for name in (
            "depth_supervision",
            "outlier_mask",
            "sparse_depth",
            "pose_geometry",
            "l2sp",
            "velocity",
            "min_motion",
            "min_speed",
            "target_motion",
            "guard_margin",
            "forget_tolerance",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) or v == math.inf) or v < 0:
                raise DlnetError(f"adaptation option {name} must be >= 0, got {v}")
        if self.warmup_steps < 0:
            raise DlnetError(f"adaptation warmup_steps must be >= 0, got {self.warmup_steps}")
        if self.max_stride < 1 or self.replay_frames < 3 or self.max_snippets < 1:
            raise DlnetError("adaptation max_stride, max_snippets must be >= 1 and replay_frames >= 3")
        if self.guard_seed in self.replay_seeds or self.guard_frames < 1:
            raise DlnetError("the guard's synthetic drive must be another seed than the replay drives' (>= 1 frame)")
        if len(self.replay_speeds) != len(self.replay_seeds):
            raise DlnetError("adaptation replay_speeds must give one speed per replay seed")
        bad = [s for s in (*self.replay_seeds, self.guard_seed) if not 0 <= s <= MAX_REPLAY_SEED]
        if bad:
            raise DlnetError(f"replay seeds must be in [0, {MAX_REPLAY_SEED}] (training seeds), got {bad}")
        return self


def check_minutes(minutes: float) -> float:
    """``--adapt-minutes``: a positive, finite number of minutes."""
    if not (isinstance(minutes, int | float) and math.isfinite(minutes) and minutes > 0):
        raise DlnetError(f"--adapt-minutes must be a positive number of minutes, got {minutes}")
    return float(minutes)
