"""The depth and reconstruct pipelines: frames -> depth / pose providers -> scale -> fusion -> outputs, streaming.

Providers (so tests can inject ground truth and check the geometry alone):

* a **depth provider** maps model-resolution frames ``(B, h, w, 3)`` uint8 and their stream positions to depth
  ``(B, h, w)`` float32 (relative units; 0 = invalid) - :class:`NetworkDepth` wraps a loaded model;
* a **pose provider** maps 3-frame snippets ``(B, 3, h, w, 3)`` uint8 (frames ``t-1, t, t+1``) and the centre
  positions ``t`` to ``(B, 2, 4, 4)``: ``[:, 0] = T_{t-1,t}`` (= T(t -> t-1), maps points of frame t into frame t-1)
  and ``[:, 1] = T_{t+1,t}`` - :class:`NetworkPose` wraps the pose network (batched, ``torch.inference_mode``).

How the snippet poses become a trajectory: the motion of step ``t -> t+1`` (``T_{t+1,t}``) has two estimates, the
forward pose of snippet ``t`` and the inverted backward pose of snippet ``t+1`` (``T_{t,t+1}^-1``); the step uses
their average (rotation: the chordal L2 mean, scipy ``Rotation.mean``; translation: arithmetic mean). The first step
(0 -> 1) only has snippet 1's backward pose and the last step (n-2 -> n-1) only snippet n-2's forward pose, so every
frame gets a pose from snippets of its own neighbourhood. Camera-to-world poses chain
``P_{t+1} = P_t @ inv(T_{t+1,t})`` with the step's translation times the frame's scale ``s_t``; ``P_0 = I``
(world = first camera).

Streaming: frames are read in batches, each frame is kept only until its scale is final (the scale window's
look-ahead, ``window // 2`` frames, plus the snippet neighbours), so memory does not grow with the video length.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from dlnet_cli.errors import DlnetError
from dlnet_cli.inference.predictor import DepthProvider, NetworkDepth, NetworkPose, PoseProvider
from dlnet_cli.inference.preprocess import Preprocessor
from dlnet_cli.io.atomic import check_output_dir
from dlnet_cli.io.frames import FrameSource
from dlnet_cli.io.gps import check_coverage
from dlnet_cli.reconstruct.run_info import _last_time
from dlnet_cli.reconstruct.stream import ScaleConfig

# ------------------------------------------------------------------------------------------------------ providers












# ------------------------------------------------------------------------------------------------------ pose math






# ---------------------------------------------------------------------------------------------------- streaming












# -------------------------------------------------------------------------------------------------------- outputs


























# ---------------------------------------------------------------------------------------------------------- setup


@dataclass
class Setup:
    """Everything a run needs, validated before any output is written."""

    source: FrameSource
    pre: Preprocessor
    depth_provider: DepthProvider
    pose_provider: PoseProvider | None
    scale: ScaleConfig
    meta: dict
    warnings: list[str]


def prepare(
    input_path: str | Path,
    weights: str | Path | None = None,
    intrinsics: str | Path | None = None,
    fov: float | None = None,
    gps: str | Path | None = None,
    camera_height: float | None = None,
    crop: str | None = None,
    no_crop: bool = False,
    every: int = 1,
    max_frames: int | None = None,
    fps: float | None = None,
    need_pose: bool = False,
    need_intrinsics: bool = False,
    min_frames: int = 3,
    allow_single_image: bool = False,
    device: str = "cpu",
    scale_window: int = 9,
    out: str | Path | None = None,
) -> Setup:
    """Open and validate the input, intrinsics, GPS file and weights; build the providers (CLI entry point).

    Raises:
        DlnetError: any problem with the inputs (one line).
    """
    import warnings as _warnings

    from dlnet_cli.geometry.camera import intrinsics_from_fov
    from dlnet_cli.inference.preprocess import parse_crop
    from dlnet_cli.io.frames import open_source
    from dlnet_cli.io.gps import load_gps
    from dlnet_cli.io.intrinsics import load_intrinsics

    notes: list[str] = []
    if gps is not None and camera_height is not None:
        raise DlnetError("--gps and --camera-height exclude each other (choose one scale source)")
    if camera_height is not None and not (math.isfinite(camera_height) and camera_height > 0):
        raise DlnetError(f"--camera-height must be positive meters, got {camera_height}")
    mode = "gps" if gps is not None else "road" if camera_height is not None else "none"
    need_pose = need_pose or mode == "gps"
    if need_pose:
        min_frames = max(min_frames, 3)
    source = open_source(input_path, fps=fps, every=every, max_frames=max_frames, min_frames=min_frames,
                         allow_single_image=allow_single_image)
    intr = None
    if intrinsics is not None:
        intr = load_intrinsics(intrinsics, image_size=None)
    elif fov is not None:
        with _warnings.catch_warnings(record=True) as caught:
            _warnings.simplefilter("always")
            intr = intrinsics_from_fov(source.width, source.height, fov)
        notes += [str(w.message) for w in caught]
    elif need_intrinsics or mode == "road":
        what = "reconstruct" if need_intrinsics else "--camera-height"
        raise DlnetError(f"{what} needs the camera intrinsics: pass --intrinsics K.txt (or --fov DEG to guess)")
    track = load_gps(gps) if gps is not None else None
    if track is not None:
        w = check_coverage(track, 0.0, _last_time(source))
        if w:
            notes.append(w)
    crop_box = parse_crop(crop) if crop is not None else None
    if crop_box is not None and no_crop:
        raise DlnetError("--crop and --no-crop exclude each other")
    if out is not None:
        check_output_dir(out, create=False)
    from dlnet_cli.models.weights import default_weights_path, load_weights

    wpath = Path(weights) if weights is not None else default_weights_path()
    model = load_weights(wpath, device=device)
    if need_pose and model.pose_net is None:
        raise DlnetError(f"{wpath} holds no pose network (depth-only weights); this run needs one")
    cfg = model.cfg
    pre = Preprocessor(
        (source.width, source.height),
        (cfg.width, cfg.height),
        intr,
        crop=crop_box,
        no_crop=no_crop,
    )
    if pre.maps is not None:
        notes.append("frames are undistorted (intrinsics carry distortion coefficients); depth refers to the "
                     "undistorted image")
    meta = {
        "weights": {"path": str(wpath), "sha256": model.sha256, "metadata": model.metadata},
        "model_config": cfg.to_dict(),
    }
    return Setup(
        source=source,
        pre=pre,
        depth_provider=NetworkDepth(model, device),
        pose_provider=NetworkPose(model, device) if need_pose else None,
        scale=ScaleConfig(mode=mode, track=track, camera_height=camera_height, window=scale_window,
                          coverage_checked=True),
        meta=meta,
        warnings=notes,
    )


