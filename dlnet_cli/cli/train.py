"""`dlnet train`: self-supervised training of the depth and pose networks (resumable, multi-GPU with torchrun)."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from dlnet_cli.cli._common import parse_size
from dlnet_cli.errors import DlnetError

HELP = "Train the depth and pose networks self-supervised on videos, image folders, synth drives or KITTI raw."


def _parse_range(text: str | None, name: str) -> tuple[int, int] | None:
    if text is None:
        return None
    try:
        a, b = (int(v) for v in text.split(":"))
    except ValueError:
        raise DlnetError(f"{name} must be START:STOP frame indices (e.g. 0:500), got {text!r}") from None
    if not 0 <= a < b:
        raise DlnetError(f"{name} {text}: need 0 <= START < STOP")
    return a, b


def _parse_model_opts(opts: list[str]) -> dict:
    out = {}
    for item in opts:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise DlnetError(f"--model-opt must be KEY=VALUE (a ModelConfig field), got {item!r}")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


def command(
    data: list[str] | None = typer.Argument(
        None,
        metavar="DATA...",
        help="Training sequences: video files, image folders, `dlnet synth` drive folders, 7-Scenes folders.",
    ),
    intrinsics: Path | None = typer.Option(
        None, "--intrinsics", "-K", help="Intrinsics file for every DATA sequence (default: a K.txt beside each)."
    ),
    kitti_root: Path | None = typer.Option(None, "--kitti-root", help="KITTI raw root (folders date/drive)."),
    split: Path | None = typer.Option(
        None, "--split", help="KITTI split file ('date/drive frame side' lines), e.g. eigen_zhou/train_files.txt."
    ),
    out: Path | None = typer.Option(
        None, "--out", "-o", help="Run folder (default runs/train; with --resume, the resumed run's)."
    ),
    resume: Path | None = typer.Option(
        None,
        "--resume",
        help="Continue the run in this folder (or checkpoint) exactly where it stopped (on its recorded data unless "
        "DATA is given).",
    ),
    init: Path | None = typer.Option(
        None,
        "--init",
        help="Start a new run from this weights file's networks (fine-tune, e.g. the bundled model); "
        "its model config (variant, size) is the run's.",
    ),
    variant: str | None = typer.Option(None, "--variant", help="Network variant: LL (default), CL or CC."),
    size: str | None = typer.Option(None, "--size", help="Training resolution WIDTHxHEIGHT (default 416x128)."),
    batch: int | None = typer.Option(None, "--batch", "-b", help="Batch size over all processes (default 12)."),
    lr: float | None = typer.Option(None, "--lr", help="Adam learning rate (default 1e-4; x0.1 every 15 epochs)."),
    epochs: int | None = typer.Option(None, "--epochs", help="Epochs (default 25)."),
    seed: int | None = typer.Option(None, "--seed", help="Seed of initialisation, data order and augmentation."),
    max_steps: int | None = typer.Option(None, "--max-steps", help="Stop after this many optimisation steps."),
    time_budget: float | None = typer.Option(
        None, "--time-budget", help="Stop (with a checkpoint) after this many minutes of this invocation."
    ),
    checkpoint_every: int | None = typer.Option(
        None, "--checkpoint-every", help="Checkpoint every N steps (default 500; always at the end)."
    ),
    depth_supervision: float | None = typer.Option(
        None, "--depth-supervision", help="Add W x scale-invariant log loss where GT depth exists (default 0: off)."
    ),
    sky_supervision: float | None = typer.Option(
        None, "--sky-supervision", help="Add W x mean disparity of GT sky pixels (synth v2 gt/sky; default 0: off)."
    ),
    outlier_mask: float | None = typer.Option(
        None,
        "--outlier-mask",
        help="Drop pixels whose photometric error exceeds K x the image's median (moving objects; default 0: off).",
    ),
    frozen_mask: bool = typer.Option(
        False,
        "--frozen-mask",
        help="Real clips (no GT depth): leave out of the photometric loss, for the whole run, the pixels the starting "
        "networks' auto-mask drops (cars driving with the camera); computed once, cached in OUT/priors.npz.",
    ),
    sparse_depth: float | None = typer.Option(
        None,
        "--sparse-depth",
        help="Real clips: add W x a robust scale-invariant loss against the depth triangulated from their feature "
        "tracks (e.g. 0.05; default 0: off); computed once, cached in OUT/priors.npz.",
    ),
    no_photometric: bool = typer.Option(
        False,
        "--no-photometric",
        help="Depth net only, from --depth-supervision (+ --sky-supervision): no pose net, warps or smoothness.",
    ),
    frame_stride: int | None = typer.Option(
        None, "--frame-stride", help="Use every N-th frame (high-fps video): snippets are frames t-N, t, t+N."
    ),
    skip_static: float | None = typer.Option(
        None, "--skip-static", help="Drop snippets whose mean abs frame difference is <= this (e.g. 0.01)."
    ),
    frames: str | None = typer.Option(
        None, "--frames", help="Use only frames START:STOP (original numbering) of every DATA sequence."
    ),
    val: list[str] | None = typer.Option(
        None, "--val", help="Validation sequence with GT depth (synth drive / 7-Scenes); repeatable."
    ),
    val_frames: str | None = typer.Option(None, "--val-frames", help="Frames START:STOP of the --val sequences."),
    val_every: int | None = typer.Option(None, "--val-every", help="Also validate every N steps (default: per epoch)."),
    no_augment: bool = typer.Option(False, "--no-augment", help="Disable flips and colour jitter."),
    amp: str | None = typer.Option(None, "--amp", help="Autocast the networks: none (default) or bf16."),
    workers: int = typer.Option(2, "--workers", "-j", help="DataLoader worker processes (video decoding)."),
    device: str = typer.Option("auto", "--device", help="auto (a GPU when present), cpu or cuda."),
    model_opt: list[str] | None = typer.Option(
        None, "--model-opt", help="Set a ModelConfig field, KEY=VALUE (ablations, e.g. c=2, linformer_k=32)."
    ),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
) -> None:
    """Train DLNet self-supervised (the paper's recipe: Adam 1e-4, x0.1 every 15 epochs, 25 epochs, batch 12,
    416x128, LL).

    Writes OUT/weights.safetensors (load it with `dlnet depth --weights`), checkpoints with the full training state
    in OUT/checkpoints, OUT/log.jsonl and OUT/loss.png. Ctrl-C or kill stops at the end of the current step with a
    checkpoint; `--resume OUT` continues exactly. Multi-GPU: `torchrun --nproc_per_node N -m dlnet_cli train ...`.
    """
    from rich.console import Console

    from dlnet_cli.train.run import TrainRequest, run_training

    train = _train_overrides(
        batch=batch, lr=lr, epochs=epochs, seed=seed, max_steps=max_steps, time_budget_min=time_budget,
        checkpoint_every=checkpoint_every, depth_supervision=depth_supervision, frame_stride=frame_stride,
        static_threshold=skip_static, val_every=val_every, amp=amp, sky_supervision=sky_supervision,
        outlier_mask=outlier_mask, sparse_depth=sparse_depth,
    )  # fmt: skip
    if no_photometric:
        train["photometric"] = False
    if no_augment:
        train["augment"] = False
    if frozen_mask:
        train["frozen_mask"] = True
    model: dict = _parse_model_opts(list(model_opt or []))
    if variant is not None:
        model["variant"] = variant.upper()
    if size is not None:
        model["width"], model["height"] = parse_size(size, example="416x128")
    if workers < 0:
        raise DlnetError("--workers must be >= 0")
    req = TrainRequest(
        data=list(data or []),
        out=out,
        intrinsics=intrinsics,
        kitti_root=kitti_root,
        split=split,
        val=list(val or []),
        frames=_parse_range(frames, "--frames"),
        val_frames=_parse_range(val_frames, "--val-frames"),
        resume=resume,
        init=init,
        device=device,
        workers=workers,
        progress=not quiet,
        train=train,
        model=model,
    )
    result = run_training(req)
    if result.rank != 0:
        return
    console = Console(stderr=True)
    run = result.checkpoint.parent.parent if result.checkpoint is not None else out
    msg = f"{result.step} steps, epoch {result.epoch}, stopped: {result.reason}; weights: {run}/weights.safetensors"
    if result.val:
        msg += f"; val AbsRel {result.val['abs_rel']:.3f} delta1 {result.val['a1']:.3f}"
    console.print(msg)
    if result.reason in ("SIGINT", "SIGTERM"):
        console.print(f"interrupted: continue with `dlnet train --resume {run}`")
        raise typer.Exit(130)


def _train_overrides(**values: object) -> dict:
    """The ``TrainConfig`` fields given on the command line (``None`` = not given, the config's default)."""
    return {key: value for key, value in values.items() if value is not None}
