"""The final fit of the pose network's last layer, after the optimisation, on the snippets the trajectory uses.

``dlnet reconstruct`` chains the pose network's ``T(t -> t+1)`` over the video's consecutive frames. The fit before
the first step (:mod:`~dlnet_cli.adapt.pose_head`) has to hold for every augmented view the losses show it, so its
ridge strength is chosen by cross-validation over snippets; on the real KITTI turn that leaves 1 degree of mean
rotation error per snippet, which a 51-frame trajectory integrates to 4.4 % ATE. This fit is asked about the snippets
it is fitted on: every candidate snippet of the video at the base stride (what the trajectory chains at <= 10 fps;
sides without a kept two-view pose keep the network's current outputs as their targets), on the features of the
adapted network, with the weak pull ``REFIT_ALPHA`` (the targets, two-view rotations good to about 0.04 degrees and
GPS meters, are better than any residual of a stronger pull). Without those anchors the weak pull extrapolates: on
7-Scenes (a third of the sides with two-view poses) the refit turned the trajectory's 1.6-degree steps into
rotations of up to tens of degrees. The guard's held-out snippets stay out of it, so they still measure what the adapted
networks do on frames they did not learn from.

It is made under the same condition as the first fit (the adapted network disagrees with the video: mean rotation
error >= ``MIN_ERROR_DEG`` or GPS length error >= ``MIN_LENGTH_ERROR``) and kept only if the guard's held-out
photometric error does not rise; otherwise the head is put back as the optimisation left it.
"""

from __future__ import annotations

import numpy as np

from dlnet_cli.adapt.guard import measure_holdout
from dlnet_cli.adapt.pose_head import fit_pose_head
from dlnet_cli.adapt.report import holdout_steps
from dlnet_cli.adapt.snippets import SnippetPlan, gps_distance
from dlnet_cli.adapt.track_poses import snippet_poses
from dlnet_cli.adapt.video import VideoFrames, video_size
from dlnet_cli.io.gps import GpsTrack
from dlnet_cli.train.dataset import Snippet, SnippetDataset
from dlnet_cli.train.trainer import Trainer

REFIT_ALPHA = 1e-3


def refit_snippets(video: VideoFrames, plan: SnippetPlan) -> list[Snippet]:
    """The base-stride snippets ``(t - s, t, t + s)`` of every candidate target of ``video`` whose three frames
    are loaded, except the guard's held-out targets."""
    s, frames = video.base_stride, video.sequence.frames
    held = {h.target for h in plan.holdout}
    return [
        Snippet(0, p - s, p, p + s)
        for p in video.targets
        if p not in held and all(q in frames for q in (p - s, p, p + s))
    ]


def refit_steps(video: VideoFrames, snippets: list[Snippet], gps: GpsTrack | None) -> np.ndarray:
    """(N, 2) GPS meters of each snippet's steps (target -> prev, target -> next); NaN without GPS."""
    if gps is None:
        return np.full((len(snippets), 2), np.nan)
    t = video.times
    return np.array(
        [(gps_distance(gps, t[sn.prev], t[sn.target]), gps_distance(gps, t[sn.target], t[sn.next])) for sn in snippets],
        dtype=np.float64,
    ).reshape(-1, 2)


def refit_pose_head(
    trainer: Trainer,
    video: VideoFrames,
    plan: SnippetPlan,
    gps: GpsTrack | None,
    hold_ds: SnippetDataset,
    holdout_error: float,
) -> dict:
    """Refit ``trainer.pose_net``'s last layer in place (see the module doc); ``holdout_error``: the guard's
    held-out photometric error of the adapted networks, which the refit must not raise. A record for run.json:
    snippets, the fit's record, the held-out error after it, and whether it was kept."""
    snippets = refit_snippets(video, plan)
    if not snippets:
        return {"fitted": False, "kept": False, "reason": "no snippet to refit on", "snippets": 0}
    ds = SnippetDataset([video.sequence], snippets, video_size(video), augment=False, seed=0)
    seq = video.sequence
    records, two_view = snippet_poses(seq.frames, snippets, seq.intrinsics.K, video.base_stride)
    saved = {k: v.detach().clone() for k, v in trainer.pose_net.state_dict().items()}
    fit = fit_pose_head(trainer, ds, records, refit_steps(video, snippets, gps), (REFIT_ALPHA,), keep_unknown=True)
    rec = {"snippets": len(snippets), "two_view_poses": two_view, **fit}
    if not fit.get("fitted"):
        return {**rec, "kept": False}
    check = measure_holdout(trainer, hold_ds)
    rec["holdout_error_after_refit"] = check.error
    rec["holdout_translation_scale_error_after_refit"] = check.scale_error(holdout_steps(plan))
    if check.error > holdout_error:
        trainer.pose_net.load_state_dict(saved)
        return {**rec, "kept": False, "reason": f"held-out photometric error rose {holdout_error:.4f} -> "
                f"{check.error:.4f}: the head stays as the optimisation left it"}
    return {**rec, "kept": True}
