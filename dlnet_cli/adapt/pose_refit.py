"""The final fit of the pose network's last layer, after the optimisation, on the snippets the trajectory uses.

``dlnet reconstruct`` chains the pose network's ``T(t -> t+1)`` over the video's consecutive frames. The fit before the
first step (:mod:`~dlnet_cli.adapt.pose_head`) has to hold for every augmented view the losses show it, so its ridge
strength is chosen by cross-validation over snippets; on the real KITTI turn that leaves 1 degree of mean rotation
error per snippet, which a 51-frame trajectory integrates to 4.4 % ATE. This fit, made once the guard has kept the
adapted networks (the held-out snippets have done their job), is asked only about the snippets it is fitted on: every
candidate snippet of the video at the base stride (what the trajectory chains at <= 10 fps), on the features of the
pose network the guard kept (adapted, or the starting one put back), with the weak pull ``REFIT_ALPHA``: the head then
reproduces what the video proves (two-view rotations good to about 0.04 degrees; directions: on a car its forward axis
turned by half of each step's rotation, :mod:`~dlnet_cli.adapt.vehicle_motion`, else the two-view ones; and step
lengths: the GPS meters, or without GPS the network's own lengths fused with the chord ratios of the snippets'
triangulated tracks over spans of one to three steps, :mod:`~dlnet_cli.adapt.step_lengths`, so the steps keep one scale
along the video). The sides without a kept two-view pose keep the network's current outputs as their targets: without
those anchors the weak pull extrapolates (on 7-Scenes, a third of the sides with two-view poses, a refit without them
turned the trajectory's 1.6-degree steps into rotations of tens of degrees). And the refit needs two-view poses on at
least ``MIN_COVERAGE`` of the sides: where most sides are anchors it has little to follow (on 7-Scenes, 36 %, with
anchors it changed nothing measurable: ATE 0.266 against 0.260 m without it; the hand-held camera's short baselines
also leave the two-view rotations 0.56 degrees off, median, against 0.04 on the KITTI turn), and stop-and-go video
(kitti-raw-seq: 53 %) is where a fit on the moving stretches would be least trusted on the stopped ones.

Only where those snippets are the trajectory's: a base stride of 1 (up to about 15 frames/s; at 30 frames/s the
adaptation's snippets are 3 frames apart while the trajectory chains consecutive ones) and every frame a snippet
target (a long video's snippets are thinned to ``max_snippets``); elsewhere a weakly pulled fit would be asked about
snippets it never saw. Made under the same condition as the first fit (the adapted network disagrees with the
video: mean rotation error >= ``MIN_ERROR_DEG`` or step length error >= ``MIN_LENGTH_ERROR`` against GPS meters,
``MIN_PROVEN_LENGTH_ERROR`` against the lengths the video proves, which are themselves good to 0.01-0.045 median
on synthetic training drives: a network closer than that is not shown wrong), and kept only if the
photometric error of those snippets (the guard's plain loss, on up to ``CHECK_SNIPPETS`` of them evenly spaced) does
not rise by more than ``CHECK_TOLERANCE`` (1 %): the fit does not look at the images' colours, so the check is not its
own objective. Otherwise the pose network is put back as the optimisation left it. The 1 %: the depth network
co-adapted with the pose network's drifting lengths, so steps that keep one scale can cost a little photometric error
(+0.4 % on training drive 33, where the refit took the pose network alone from 0.65 to 0.10 m), while the failures
the check is for cost far more (a refit that turned 7-Scenes' steps by tens of degrees; held-out errors +9 % and more
where the guard reverted).
"""

from __future__ import annotations

import numpy as np

from dlnet_cli.adapt.guard import measure_holdout, pose_state
from dlnet_cli.adapt.pose_head import MIN_LENGTH_ERROR, fit_pose_head, head_features
from dlnet_cli.adapt.snippets import snippet_gps_steps
from dlnet_cli.adapt.step_lengths import chord_ratios, fuse_lengths, step_geometry
from dlnet_cli.adapt.track_poses import snippet_poses
from dlnet_cli.adapt.vehicle_motion import vehicle_directions
from dlnet_cli.adapt.video import VideoFrames, video_size
from dlnet_cli.io.gps import GpsTrack
from dlnet_cli.train.dataset import Snippet, SnippetDataset
from dlnet_cli.train.trainer import Trainer

REFIT_ALPHA = 1e-5
CHECK_SNIPPETS = 48
MIN_COVERAGE = 0.8
MIN_PROVEN_LENGTH_ERROR = 0.05  # the proven lengths are good to 0.01-0.045 (median, training drives): no closer
CHECK_TOLERANCE = 0.01  # see the module doc


def refit_snippets(video: VideoFrames) -> list[Snippet]:
    """The base-stride snippets ``(t - s, t, t + s)`` of every candidate target of ``video`` whose three frames
    are loaded."""
    s, frames = video.base_stride, video.sequence.frames
    return [Snippet(0, p - s, p, p + s) for p in video.targets if all(q in frames for q in (p - s, p, p + s))]


def _not_the_trajectory(video: VideoFrames) -> str | None:
    """Why the video's snippets are not the ones the trajectory chains (then no refit), or None."""
    if video.base_stride != 1:
        return (f"the snippets are {video.base_stride} frames apart ({video.fps:g} frames/s) while the trajectory "
                "chains consecutive frames: a refit on them would be asked about others")
    if len(video.targets) < video.count - 2:
        return (f"the adaptation holds {len(video.targets)} of the video's {video.count - 2} snippets (max_snippets):"
                " a refit on them would be asked about the others")
    return None


def refit_steps(video: VideoFrames, snippets: list[Snippet], gps: GpsTrack | None) -> np.ndarray:
    """(N, 2) GPS meters of each snippet's steps (target -> prev, target -> next); NaN without GPS."""
    if gps is None:
        return np.full((len(snippets), 2), np.nan)
    return np.array([snippet_gps_steps(gps, video.times, sn) for sn in snippets], dtype=np.float64).reshape(-1, 2)


def proven_lengths(
    trainer: Trainer, video: VideoFrames, snippets: list[Snippet], ds: SnippetDataset, records: dict[int, np.ndarray]
) -> tuple[np.ndarray, dict]:
    """Without GPS: the step lengths (N, 2) of ``snippets`` (``ds`` their un-augmented dataset, ``records`` their
    two-view poses) in the network's units, its own lengths fused with the chord ratios the video proves
    (:mod:`~dlnet_cli.adapt.step_lengths`); and the fusion's record."""
    _, out = head_features(trainer, ds, flip=False)
    seq = video.sequence
    ratios = chord_ratios(seq.frames, [sn.target for sn in snippets], seq.intrinsics.K, video.base_stride)
    return fuse_lengths(step_geometry(snippets, records, out), ratios)


def refit_pose_head(
    trainer: Trainer, video: VideoFrames, gps: GpsTrack | None, tolerance: float = CHECK_TOLERANCE,
    alpha: float = REFIT_ALPHA,
) -> dict:
    """Refit ``trainer.pose_net``'s last layer in place (see the module doc); kept if the check's photometric error
    after is at most ``(1 + tolerance)`` times the one before. A record for run.json: snippets, the two-view poses,
    the fit's record, the check's errors, and whether it was kept."""
    why = _not_the_trajectory(video)
    snippets = refit_snippets(video) if why is None else []
    if not snippets:
        return {"fitted": False, "kept": False, "reason": why or "no snippet to refit on", "snippets": 0}
    seq = video.sequence
    records, two_view = snippet_poses(seq.frames, snippets, seq.intrinsics.K, video.base_stride)
    coverage = two_view["sides_kept"] / max(two_view["sides"], 1)
    if coverage < MIN_COVERAGE:
        return {"snippets": len(snippets), "two_view_poses": two_view, "fitted": False, "kept": False,
                "reason": f"two-view poses on {coverage:.0%} of the sides (< {MIN_COVERAGE:.0%}): a fit that follows "
                "them would bend the others"}
    records, vehicle = vehicle_directions(records)
    size = video_size(video)
    ds = SnippetDataset([seq], snippets, size, augment=False, seed=0)
    pick = np.unique(np.round(np.linspace(0, len(snippets) - 1, min(CHECK_SNIPPETS, len(snippets)))).astype(int))
    check_ds = SnippetDataset([seq], [snippets[i] for i in pick], size, augment=False, seed=0)
    saved = pose_state(trainer)
    before = measure_holdout(trainer, check_ds).error
    if gps is None:
        steps, lengths = proven_lengths(trainer, video, snippets, ds, records)
    else:
        steps, lengths = refit_steps(video, snippets, gps), None
    metric = gps is not None
    fit = fit_pose_head(trainer, ds, records, steps, (alpha,), keep_unknown=True, min_step=0.05 if metric else 0.0,
                        min_length_error=MIN_LENGTH_ERROR if metric else MIN_PROVEN_LENGTH_ERROR)
    rec = {"snippets": len(snippets), "two_view_poses": two_view, "vehicle_motion": vehicle, "step_lengths": lengths,
           **fit}
    if not fit.get("fitted"):
        return {**rec, "kept": False}
    after = measure_holdout(trainer, check_ds).error
    rec["check"] = {"snippets": len(check_ds), "photometric_error_before": before, "photometric_error_after": after}
    if not after <= before * (1.0 + tolerance):
        trainer.pose_net.load_state_dict(saved)
        return {**rec, "kept": False, "reason": f"the photometric error of the refit snippets rose {before:.4f} -> "
                f"{after:.4f}: the pose network stays as the optimisation left it"}
    return {**rec, "kept": True}
