"""What ``dlnet depth`` and ``dlnet reconstruct`` run with, validated before any output is written: the frame
source, intrinsics, scale source (GPS file or camera height), crop, weights, the :class:`Preprocessor` and the
network providers (:func:`prepare` -> :class:`Setup`). Every problem with the inputs is a one-line
:class:`~dlnet_cli.errors.DlnetError`.

``dlnet depth`` on a folder of photos (no intrinsics, no ``--fov``, no scale source) processes each photo at its own
size (:class:`~dlnet_cli.reconstruct.stream.PreprocessorPerSize`); anything else is one camera's sequence and needs
images of one size.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from dlnet_cli.errors import DlnetError
from dlnet_cli.geometry.camera import Intrinsics
from dlnet_cli.inference.predictor import DepthProvider, PoseProvider
from dlnet_cli.inference.preprocess import Preprocessor
from dlnet_cli.io.atomic import check_output_dir
from dlnet_cli.io.frames import FrameSource
from dlnet_cli.io.gps import GpsTrack, check_coverage
from dlnet_cli.reconstruct.run_info import last_time
from dlnet_cli.reconstruct.stream import PreprocessorPerSize, ScaleConfig


@dataclass
class Setup:
    """Everything a run needs, validated before any output is written; ``photos`` is set when each image of the
    input is processed at its own size (``pre`` is then the first image's preprocessor)."""

    source: FrameSource
    pre: Preprocessor
    depth_provider: DepthProvider
    pose_provider: PoseProvider | None
    scale: ScaleConfig
    meta: dict
    warnings: list[str]
    photos: PreprocessorPerSize | None = None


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
    photos: bool = False,
    device: str = "cpu",
    scale_window: int = 9,
    out: str | Path | None = None,
    backend: str = "torch",
    precision: str = "fp32",
    threads: int | None = None,
    scale_check: bool = False,
    gps_offset: float = 0.0,
) -> Setup:
    """Open and validate the input, intrinsics, GPS file and weights; build the providers (CLI entry point).

    ``photos``: an image folder may hold photos of different sizes, each processed at its own, unless intrinsics
    (``intrinsics`` / ``fov``), a scale source or the pose network make it a sequence. ``scale_check``
    (``dlnet reconstruct``): ``gps`` and ``camera_height`` together: GPS sets the scale, the road plane is checked
    beside it. ``gps_offset``: seconds added to the GPS file's times.

    Raises:
        DlnetError: any problem with the inputs (one line).
    """
    from dlnet_cli.inference.preprocess import parse_crop
    from dlnet_cli.io.frames import open_source

    mode = _scale_mode(gps, camera_height, scale_check)
    need_pose = need_pose or mode == "gps"
    if need_pose:
        min_frames = max(min_frames, 3)
    photos = photos and intrinsics is None and fov is None and mode == "none" and not need_pose and not need_intrinsics
    source = open_source(input_path, fps=fps, every=every, max_frames=max_frames, min_frames=min_frames,
                         allow_single_image=allow_single_image, one_size=not photos)
    notes: list[str] = []
    needed_by = "reconstruct" if need_intrinsics else "--camera-height" if mode == "road" else None
    intr = _intrinsics(intrinsics, fov, source, needed_by, notes)
    track = _gps_track(gps, source, notes, gps_offset)
    crop_box = parse_crop(crop) if crop is not None else None
    if crop_box is not None and no_crop:
        raise DlnetError("--crop and --no-crop exclude each other")
    if out is not None:
        check_output_dir(out, create=False)
    from dlnet_cli.inference.backends import build_providers, choose

    choice = choose(backend, precision, threads)  # --backend / --precision / --threads (auto says its pick)
    model, meta = _load_model(weights, device, need_pose)
    meta["inference"] = choice.to_dict()
    depth_provider, pose_provider = build_providers(model, choice, need_pose, device)
    pre = Preprocessor((source.width, source.height), (model.cfg.width, model.cfg.height), intr, crop=crop_box,
                       no_crop=no_crop)
    if pre.maps is not None:
        notes.append("frames are undistorted (intrinsics carry distortion coefficients); depth refers to the "
                     "undistorted image")
    return Setup(
        source=source,
        pre=pre,
        depth_provider=depth_provider,
        pose_provider=pose_provider,
        scale=ScaleConfig(mode=mode, track=track, camera_height=camera_height, window=scale_window,
                          coverage_checked=True),
        meta=meta,
        warnings=notes,
        photos=PreprocessorPerSize(pre, crop=crop_box, no_crop=no_crop) if photos and source.kind == "image folder"
        else None,
    )


def _scale_mode(gps: str | Path | None, camera_height: float | None, both: bool = False) -> str:
    """"gps", "road" (camera height) or "none", after checking the two options (``both``: GPS wins, the camera
    height stays for the road-plane check)."""
    if gps is not None and camera_height is not None and not both:
        raise DlnetError("--gps and --camera-height exclude each other in dlnet depth (choose one scale source; "
                         "dlnet reconstruct takes both: GPS scale, road-plane check)")
    if camera_height is not None and not (math.isfinite(camera_height) and camera_height > 0):
        raise DlnetError(f"--camera-height must be positive meters, got {camera_height}")
    return "gps" if gps is not None else "road" if camera_height is not None else "none"


def _intrinsics(
    path: str | Path | None, fov: float | None, source: FrameSource, needed_by: str | None, notes: list[str]
) -> Intrinsics | None:
    """The intrinsics file, else a guess from ``fov`` (its warnings go to ``notes``), else None unless
    ``needed_by`` (what needs them) makes it an error."""
    import warnings

    from dlnet_cli.geometry.camera import intrinsics_from_fov
    from dlnet_cli.io.intrinsics import load_intrinsics

    if path is not None:
        return load_intrinsics(path, image_size=None)
    if fov is not None:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            intr = intrinsics_from_fov(source.width, source.height, fov)
        notes += [str(w.message) for w in caught]
        return intr
    if needed_by is not None:
        raise DlnetError(f"{needed_by} needs the camera intrinsics: pass --intrinsics K.txt (or --fov DEG to guess)")
    return None


def _gps_track(path: str | Path | None, source: FrameSource, notes: list[str], offset: float = 0.0) -> GpsTrack | None:
    """The GPS file (None without one; ``offset`` s added to its times); its coverage warning of the source's time
    span goes to ``notes``."""
    from dlnet_cli.io.gps import load_gps

    if path is None:
        return None
    track = load_gps(path, offset)
    w = check_coverage(track, 0.0, last_time(source))
    if w:
        notes.append(w)
    return track


def _load_model(weights: str | Path | None, device: str, need_pose: bool):
    """The weights (default: the bundled ones) and their run.json metadata; a pose network when ``need_pose``."""
    from dlnet_cli.models.weights import default_weights_path, load_weights

    wpath = Path(weights) if weights is not None else default_weights_path()
    model = load_weights(wpath, device=device)
    if need_pose and model.pose_net is None:
        raise DlnetError(f"{wpath} holds no pose network (depth-only weights); this run needs one")
    meta = {
        "weights": {"path": str(wpath), "sha256": model.sha256, "metadata": model.metadata},
        "model_config": model.cfg.to_dict(),
    }
    return model, meta
