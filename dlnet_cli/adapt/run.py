"""``dlnet adapt`` as one call (:func:`run_adaptation`): read the video, plan its snippets, render the replay,
fine-tune through the trainer for the wall-clock budget, guard, write the run folder.

Run folder (``OUT``)::

    weights.safetensors   the adapted networks, or a byte copy of the starting weights when the guard reverted
                          (always loadable with ``--weights``)
    run.json              options, snippets (trained, held out, skipped and why), replay, steps, time, samples/s,
                          losses before / after, the guard's decision (:mod:`~dlnet_cli.adapt.report`)
    log.jsonl, loss.png   one line per step (loss terms, samples/s), the curve

The adapted weights belong to that video (a file of its own): never to the bundled default.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dlnet_cli.adapt.extra import L2SP, ExtraLosses, TwoViewPoseLoss, VelocityLoss
from dlnet_cli.adapt.guard import (
    GuardDecision,
    HeldOut,
    decide,
    measure_holdout,
    pick_pose_network,
    pose_state,
    synthetic_abs_rel,
)
from dlnet_cli.adapt.loop import LoopResult, MixedBatches, run_loop
from dlnet_cli.adapt.masks import MaskedSnippets, frozen_masks
from dlnet_cli.adapt.metric import fit_metric_scale, rescale_
from dlnet_cli.adapt.options import AdaptOptions
from dlnet_cli.adapt.pose_head import fit_pose_head
from dlnet_cli.adapt.pose_refit import refit_pose_head
from dlnet_cli.adapt.replay import Replay, build_replay, guard_drive
from dlnet_cli.adapt.report import adapt_summary, holdout_steps
from dlnet_cli.adapt.snippets import SnippetPlan, plan_snippets
from dlnet_cli.adapt.track_poses import snippet_poses
from dlnet_cli.adapt.video import VideoFrames, load_video, open_video, video_size
from dlnet_cli.config import TrainConfig
from dlnet_cli.errors import DlnetError
from dlnet_cli.geometry.camera import Intrinsics
from dlnet_cli.inference.preprocess import Preprocessor
from dlnet_cli.io.atomic import atomic_path, check_output_dir, write_json
from dlnet_cli.io.gps import GpsTrack
from dlnet_cli.train.dataset import SnippetDataset
from dlnet_cli.train.sparse_loss import SparseDepthLoss
from dlnet_cli.train.tracks import snippet_sparse_depths
from dlnet_cli.train.trainer import Trainer


@dataclass
class AdaptRequest:
    """What to adapt: the input (``fps`` / ``max_frames`` as the command reads it), its intrinsics (native
    resolution), crop, GPS track, the starting weights (None: the bundled ones), the run folder, the options."""

    input: Path
    out: Path
    intrinsics: Intrinsics | None = None
    crop: tuple[int, int, int, int] | None = None
    no_crop: bool = False
    fps: float | None = None
    max_frames: int | None = None
    gps: GpsTrack | None = None
    weights: Path | None = None
    device: str = "cpu"
    options: AdaptOptions = field(default_factory=AdaptOptions)
    progress: bool = True
    replay_cache: Path | None = None
    preprocessor: Preprocessor | None = None  # the command's own (then intrinsics / crop are not used)
    keep_rejected: bool = False  # also write networks the guard rejected (OUT/rejected.safetensors)


@dataclass
class AdaptResult:
    """The weights file to use (adapted or the starting weights' copy), whether the adaptation was kept, the
    run.json summary, whether Ctrl-C stopped it."""

    weights: Path
    kept: bool
    summary: dict
    interrupted: bool = False

    @property
    def proven_lengths(self) -> bool:
        """Whether the kept pose network follows step lengths the video proves (no GPS; refit to them, or found within
        their accuracy): its steps keep one scale, so a per-frame scale would only add the scale source's noise."""
        refit = self.summary.get("pose_refit") or {}
        used = (refit.get("step_lengths") or {}).get("ratios_used", 0)
        return bool(self.kept and (refit.get("kept") or refit.get("agrees")) and not self.summary.get("gps") and used)

    def line(self) -> str:
        """The one-line report for stderr."""
        g, lp = self.summary["guard"], self.summary.get("loop") or {}
        sn = self.summary["snippets"]
        why = ", ".join(f"{v} {k}" for k, v in sn["skipped_by_reason"].items()) or "none"
        head = (f"adapt: {lp.get('steps', 0)} steps in {lp.get('seconds', 0):.0f} s ({lp.get('samples_per_s', 0):.2f} "
                f"samples/s); {sn['train']} snippets trained, {sn['holdout']} held out, {sn['skipped']} skipped "
                f"({why})")
        verdict = "kept the adapted weights" if self.kept else "REVERTED to the starting weights"
        if self.kept and (self.summary.get("pose_network") or {}).get("pose_network") == "start":
            verdict += " (the depth network; the pose network is the starting one: it warps the held-out better)"
        refit = self.summary.get("pose_refit") or {}
        if refit.get("kept"):
            e0, e1 = refit["rotation_error_deg_before"]["mean"], refit["rotation_error_deg_after"]["mean"]
            verdict += f" (pose head refit on {refit['snippets']} snippets: rotation error {e0} -> {e1} deg)"
        return f"{head}; {verdict}: {g['reason']}; weights: {self.weights}"


def _load_start(weights: Path | None, device: str):
    from dlnet_cli.models.weights import default_weights_path, load_weights

    path = Path(weights) if weights is not None else default_weights_path()
    model = load_weights(path, device=device)
    if model.pose_net is None:
        raise DlnetError(f"--adapt needs weights with a pose network; {path} holds a depth network only")
    return model


def _make_trainer(
    model, opts: AdaptOptions, video_ds: SnippetDataset, replay: Replay, out: Path, device: str
) -> Trainer:
    """A Trainer on video + replay snippets, started from ``model``'s networks."""
    seqs = list(video_ds.sequences)
    snippets = list(video_ds.snippets)
    if replay.dataset is not None:
        off = len(seqs)
        seqs += replay.dataset.sequences
        snippets += [type(s)(s.sequence + off, s.prev, s.target, s.next) for s in replay.dataset.snippets]
    size = video_ds.size
    both = SnippetDataset(seqs, snippets, size, augment=True, seed=opts.seed)
    n_replay = opts.replay_per_batch if replay.dataset is not None else 0
    cfg = TrainConfig(
        lr=opts.lr,
        batch=min(opts.video_per_batch + n_replay, len(both)),
        seed=opts.seed,
        depth_supervision=opts.depth_supervision if n_replay else 0.0,
        outlier_mask=opts.outlier_mask,
        checkpoint_every=10**9,
    )
    trainer = Trainer(
        model.cfg,
        cfg,
        both,
        out,
        device=device,
        workers=0,
        data_desc={"adapt": True, "video": video_ds.sequences[0].name},
    )
    trainer.load_networks(model)
    if opts.pose_lr != 1.0:
        _pose_lr(trainer, opts.lr * opts.pose_lr)
    return trainer


def _pose_lr(trainer: Trainer, lr: float) -> None:
    """A fresh Adam with the pose network's parameters at ``lr`` (the depth network's keep the trainer's): the
    bundled pose network barely rotates (0.1 degrees where a turn has 2.7 a frame) and its outputs are scaled by
    0.01, so at the depth network's rate it cannot learn a turn within minutes."""
    import torch

    pose = {id(p) for p in trainer.pose_net.parameters()}
    groups = [
        {"params": [p for p in trainer.params if id(p) not in pose]},
        {"params": [p for p in trainer.params if id(p) in pose], "lr": lr},
    ]
    cfg = trainer.cfg
    trainer.optimizer = torch.optim.Adam(groups, lr=cfg.lr)
    trainer.scheduler = torch.optim.lr_scheduler.StepLR(trainer.optimizer, cfg.lr_step_epochs, cfg.lr_gamma)


def _extra_losses(trainer: Trainer, opts: AdaptOptions, gps: bool, head: dict | None) -> ExtraLosses | None:
    """The extra losses of the run; the two-view pose loss only where the pose head was fitted (the video showed
    the network wrong: on a video where it agrees, kitti-raw-seq's stop-and-go traffic, the noisy directions of slow
    snippets made the held-out photometric error rise by 9 % and the guard revert)."""
    losses = []
    if gps and opts.velocity > 0:
        losses.append(VelocityLoss(opts.velocity))
    if opts.sparse_depth > 0:
        cfg = trainer.model_cfg
        losses.append(SparseDepthLoss(opts.sparse_depth, cfg.min_depth, cfg.max_depth))
    if opts.pose_geometry > 0 and head is not None and head.get("fitted"):
        losses.append(TwoViewPoseLoss(opts.pose_geometry))
    if opts.l2sp > 0:
        losses.append(L2SP(trainer.params, opts.l2sp))
    return ExtraLosses(losses) if losses else None


def _write_weights(
    out: Path, trainer: Trainer | None, model, kept: bool, meta: dict[str, str], keep_rejected: bool = False
) -> Path:
    """``OUT/weights.safetensors``: the adapted networks when kept, else a byte copy of the starting file (and,
    with ``keep_rejected``, the rejected networks in ``OUT/rejected.safetensors`` for inspection)."""
    from dlnet_cli.models.weights import save_weights

    path = out / "weights.safetensors"
    if kept and trainer is not None:
        save_weights(path, trainer.model_cfg, trainer.depth_net, trainer.pose_net, metadata=meta)
        return path
    with atomic_path(path) as tmp:
        shutil.copyfile(model.path, tmp)
    if keep_rejected and trainer is not None:
        meta = {**meta, "rejected_by_guard": "true"}
        save_weights(out / "rejected.safetensors", trainer.model_cfg, trainer.depth_net, trainer.pose_net, meta)
    return path


def _metric_start(trainer: Trainer, video: VideoFrames, plan: SnippetPlan, opts: AdaptOptions) -> dict | None:
    """With GPS: fit and apply the global metric scale (:mod:`~dlnet_cli.adapt.metric`) on up to 24 evenly
    spaced training snippets; its record for run.json (None without GPS steps)."""
    if not plan.steps_m or opts.velocity <= 0:
        return None
    pick = np.unique(np.round(np.linspace(0, len(plan.train) - 1, min(24, len(plan.train)))).astype(int))
    snippets = [plan.train[i] for i in pick]
    ds = SnippetDataset([video.sequence], snippets, video_size(video), augment=False, seed=opts.seed)
    steps = np.array([plan.steps_m[sn.target] for sn in snippets], dtype=np.float64)
    factor = fit_metric_scale(trainer, ds, steps)
    if factor is None:
        return {"factor": None, "snippets": len(snippets), "note": "no GPS step above 5 cm"}
    rescale_(trainer, factor)
    return {
        "factor": factor,
        "snippets": len(snippets),
        "min_depth": trainer.model_cfg.min_depth,
        "max_depth": trainer.model_cfg.max_depth,
    }


def _video_maps(
    trainer: Trainer, video: VideoFrames, plan: SnippetPlan, video_ds: SnippetDataset, opts: AdaptOptions
) -> tuple[SnippetDataset, dict[str, dict | None]]:
    """The training snippets with the starting networks' frozen auto-mask (:mod:`~dlnet_cli.adapt.masks`), the
    triangulated sparse depth (:mod:`~dlnet_cli.train.tracks`) and the two-view poses
    (:mod:`~dlnet_cli.adapt.track_poses`), each when on, and their records for run.json."""
    masks = sparse = poses = frozen = tracks = two_view = None
    if opts.frozen_mask:
        plain = SnippetDataset([video.sequence], plan.train, video_ds.size, augment=False, seed=opts.seed)
        masks = frozen_masks(trainer, plain)
        frozen = {"snippets": len(masks), "dropped_fraction": float(np.mean([1.0 - m.mean() for m in masks.values()]))}
    if opts.sparse_depth > 0:
        seq, targets = video.sequence, [sn.target for sn in plan.train]
        K = seq.intrinsics.K
        sparse, tracks = snippet_sparse_depths(seq.frames, targets, K, video.base_stride, opts.max_stride)
        tracks["weight"] = opts.sparse_depth
    if opts.pose_geometry > 0:
        seq = video.sequence
        poses, two_view = snippet_poses(seq.frames, plan.train, seq.intrinsics.K, video.base_stride)
        two_view["weight"] = opts.pose_geometry
    records = {"frozen_mask": frozen, "sparse_depth": tracks, "two_view_poses": two_view}
    if masks is None and sparse is None and poses is None:
        return video_ds, records
    return MaskedSnippets(video_ds, masks, sparse, poses), records


def _pose_head(
    trainer: Trainer, video: VideoFrames, plan: SnippetPlan, video_ds: SnippetDataset, opts: AdaptOptions
) -> dict | None:
    """With two-view poses: the closed-form start of the pose network's last layer
    (:mod:`~dlnet_cli.adapt.pose_head`, GPS meters where known); its record for run.json (None when off). Without
    a fit nothing uses the two-view poses, so they leave the video's batches."""
    poses = getattr(video_ds, "poses", None)
    if poses is None:
        return None
    head = None
    if opts.pose_head:
        plain = SnippetDataset([video.sequence], plan.train, video_ds.size, augment=False, seed=opts.seed)
        nan2 = (float("nan"), float("nan"))
        steps = np.array([plan.steps_m.get(sn.target, nan2) for sn in plan.train], dtype=np.float64).reshape(-1, 2)
        head = fit_pose_head(trainer, plain, poses, steps)
    if not (head or {}).get("fitted"):
        video_ds.poses = None
    return head


def _nothing_to_adapt(plan: SnippetPlan) -> str | None:
    if not plan.train or not plan.holdout:
        n = len(plan.train) + len(plan.holdout) + plan.excluded
        return (
            f"only {n} moving snippet(s) ({len(plan.skipped)} skipped without ego-motion): too few to adapt "
            "and hold some out for the guard"
        )
    return None


def run_adaptation(req: AdaptRequest) -> AdaptResult:
    """Adapt the starting weights to ``req.input`` and write the run folder (see the module doc)."""
    opts = req.options.check()
    model = _load_start(req.weights, req.device)
    src = open_video(req.input, req.fps, req.max_frames)
    pre = req.preprocessor or Preprocessor(
        (src.width, src.height), (model.cfg.width, model.cfg.height), req.intrinsics, crop=req.crop, no_crop=req.no_crop
    )
    if pre.out_size != (model.cfg.width, model.cfg.height) or pre.in_size != (src.width, src.height):
        raise DlnetError(f"the preprocessing ({pre.in_size} -> {pre.out_size}) does not fit the video and weights")
    if pre.K is None:
        raise DlnetError("--adapt needs the camera intrinsics: pass --intrinsics K.txt (or --fov DEG to guess)")
    out = check_output_dir(req.out)
    video = load_video(src, pre, opts.max_stride, opts.max_snippets)
    plan = plan_snippets(video, opts, req.gps)
    skip = _nothing_to_adapt(plan)
    if skip is not None:
        decision = GuardDecision(float("nan"), float("nan"), False, skip)
        return _finish(req, out, model, None, video, plan, None, None, (None, None), decision, pre)
    replay = build_replay(opts, pre.out_size, req.replay_cache)
    size = pre.out_size
    video_ds = SnippetDataset([video.sequence], plan.train, size, augment=True, seed=opts.seed)
    hold_ds = SnippetDataset([video.sequence], plan.holdout, size, augment=False, seed=opts.seed)
    trainer = _make_trainer(model, opts, video_ds, replay, out, req.device)
    (out / "log.jsonl").write_text("")
    guard_seq = guard_drive(opts, size, req.replay_cache)
    synth_before = synthetic_abs_rel(trainer, guard_seq) if guard_seq is not None else None
    before = measure_holdout(trainer, hold_ds)
    video_ds, records = _video_maps(trainer, video, plan, video_ds, opts)
    metric = _metric_start(trainer, video, plan, opts)
    start_pose = pose_state(trainer)
    records["pose_head"] = _pose_head(trainer, video, plan, video_ds, opts)
    trainer.extra_loss = _extra_losses(trainer, opts, req.gps is not None, records["pose_head"])
    replay_steps = replay.step_m if req.gps is not None else []
    batches = MixedBatches(
        video_ds, replay.dataset, opts.video_per_batch, opts.replay_per_batch, opts.seed, plan.steps_m, replay_steps
    )
    loop = run_loop(trainer, batches, opts, out / "log.jsonl", req.progress)
    trainer.extra_loss = None
    after, records["pose_network"] = pick_pose_network(trainer, hold_ds, start_pose, measure_holdout(trainer, hold_ds))
    synth = None if guard_seq is None else (synth_before, synthetic_abs_rel(trainer, guard_seq))
    decision = decide(before.error, after.error, opts.guard_margin, loop.failure, synth, opts.forget_tolerance)
    if loop.steps == 0 and loop.failure is None:
        decision = GuardDecision(before.error, after.error, False, "no optimisation step was completed")
    if decision.kept and opts.pose_refit and opts.pose_geometry > 0:
        records["pose_refit"] = refit_pose_head(trainer, video, req.gps)
    extras = {"metric_scale": metric, **records}
    return _finish(req, out, model, trainer, video, plan, replay, loop, (before, after), decision, pre, extras)


def _finish(
    req: AdaptRequest,
    out: Path,
    model,
    trainer: Trainer | None,
    video: VideoFrames,
    plan: SnippetPlan,
    replay: Replay | None,
    loop: LoopResult | None,
    held: tuple[HeldOut | None, HeldOut | None],
    decision: GuardDecision,
    pre: Preprocessor,
    extras: dict | None = None,
) -> AdaptResult:
    """Write the weights, loss.png and run.json; the result."""
    from dlnet_cli.train.curves import update_plot

    meta = {
        "trained_with": "dlnet adapt",
        "adapted_from": model.sha256,
        "adapt_video": str(req.input),
        "adapt_steps": str(loop.steps if loop else 0),
    }
    path = _write_weights(out, trainer, model, decision.kept, meta, req.keep_rejected)
    steps = holdout_steps(plan)
    summary = adapt_summary(req, model, path, video, plan, replay, loop, held, steps, decision, pre)
    summary.update(extras or {})
    write_json(out / "run.json", summary)
    if loop is not None and loop.steps:
        update_plot(out / "log.jsonl", out / "loss.png")
    interrupted = loop is not None and loop.reason == "interrupted"
    return AdaptResult(path, decision.kept, summary, interrupted)


def adapt_before_run(
    input: Path,
    out: Path,
    pre: Preprocessor,
    weights: Path | None,
    gps: GpsTrack | None,
    minutes: float,
    fps: float | None = None,
    max_frames: int | None = None,
    device: str = "cpu",
    progress: bool = True,
) -> AdaptResult:
    """``dlnet depth / reconstruct --adapt``: adapt into ``OUT/adapt`` (a run folder like ``dlnet adapt``'s) with
    the command's own preprocessing, before the command runs with ``result.weights``."""
    opts = AdaptOptions(minutes=minutes)
    req = AdaptRequest(
        input=Path(input),
        out=Path(out) / "adapt",
        fps=fps,
        max_frames=max_frames,
        gps=gps,
        weights=weights,
        device=device,
        options=opts,
        progress=progress,
        preprocessor=pre,
    )
    return run_adaptation(req)
