"""``dlnet reconstruct --save-frames``: the frames the exporters need (:class:`FrameSaver`), and reading them back
from a run folder (:func:`load_saved_run` -> :class:`SavedRun`).

Written, for every fused frame (stream position a multiple of ``--every``), into ``frames/`` of the run folder
(staged in a temporary folder and renamed at the end, so ``frames/`` is always complete):

* ``frames/NNNNNN.png``: the undistorted, cropped input frame at its native resolution (``NNNNNN`` = input frame
  index), RGB 8 bit; the crop is the preprocessing's ``box`` (no resize);
* ``frames/K.txt``: the 3x3 K of those images (pixel centers at integer coordinates), ``pre.K_in.crop(*box)``;
* ``frames/depth/NNNNNN.npy``: the frame's depth at the model's resolution, float32, scaled (meters with a scale
  source), 0 = invalid, unfiltered. Model pixel ``(u, v)`` sits at ``((u + 0.5) * sx - 0.5, (v + 0.5) * sy - 0.5)``
  of the saved image, ``sx = crop_w / model_w`` (the exact resize rule of :mod:`dlnet_cli.geometry.camera`);
* ``frames/sky/NNNNNN.png`` (unless ``--no-sky-mask``): the frame's sky mask at the model's resolution, 255 = sky
  (:mod:`dlnet_cli.masks.sky`), the pixels fusion left out as sky.

run.json's ``saved_frames`` names the folder, sizes, both intrinsics and, per frame, its name, input index, video
time and stream position (= its row of ``trajectory_kitti.txt``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dlnet_cli.errors import DlnetError
from dlnet_cli.geometry.camera import Intrinsics
from dlnet_cli.inference.preprocess import Preprocessor
from dlnet_cli.io.depthmaps import write_npy
from dlnet_cli.io.images import read_rgb, write_png
from dlnet_cli.io.intrinsics import write_intrinsics
from dlnet_cli.io.staged import StagedDir
from dlnet_cli.io.trajectories import read_trajectory_kitti
from dlnet_cli.reconstruct.stream import FrameResult

FRAMES_DIR = "frames"


def native_intrinsics(pre: Preprocessor) -> Intrinsics:
    """K of the undistorted, cropped frames at their native resolution: ``pre.K_in.crop(*pre.box)``."""
    if pre.K_in is None:
        raise DlnetError("--save-frames needs the camera intrinsics (--intrinsics K.txt)")
    return pre.K_in.crop(*pre.box)


class FrameSaver:
    """Writes ``frames/`` (see the module docstring) for the frames at positions that are multiples of ``every``;
    :meth:`finish` renames the staged folder onto ``out/frames`` and returns run.json's ``saved_frames``,
    :meth:`close` deletes it unless finished. Needs each :class:`FrameResult`'s input frame (``keep_input``)."""

    def __init__(self, pre: Preprocessor, out: Path, every: int = 1):
        self.pre = pre
        self.every = every
        self.K = native_intrinsics(pre)
        self.staged = StagedDir(Path(out) / FRAMES_DIR)
        self.frames: list[dict] = []

    def add(self, res: FrameResult) -> None:
        """Save frame ``res`` (native crop + model-resolution depth) when its position is a multiple of ``every``."""
        if res.position % self.every:
            return
        rgb = res.frame.rgb
        if rgb.size == 0:
            raise RuntimeError("FrameSaver needs the input frames (stream_frames(keep_input=True))")
        x0, y0, w, h = self.pre.box
        crop = self.pre.undistort(rgb)[y0 : y0 + h, x0 : x0 + w]
        name = f"{res.frame.index:06d}"
        write_png(self.staged.tmp / f"{name}.png", crop)
        write_npy(self.staged.tmp / "depth" / f"{name}.npy", np.asarray(res.depth, dtype=np.float32))
        if res.sky is not None:
            write_png(self.staged.tmp / "sky" / f"{name}.png", res.sky.astype(np.uint8) * 255)
        self.frames.append({"name": name, "index": res.frame.index, "time": res.frame.time,
                            "position": res.position})

    def finish(self, fusion=None, poses: np.ndarray | None = None) -> dict:
        """Write ``frames/K.txt``, commit ``frames/``; run.json's ``saved_frames`` (the arguments, the frame-sink
        interface of :class:`~dlnet_cli.reconstruct.reconstruct_run.Reconstruction`, are not used)."""
        write_intrinsics(self.staged.tmp / "K.txt", self.K)
        self.staged.commit()
        w, h = self.pre.out_size
        return {
            "folder": FRAMES_DIR,
            "images": "frames/NNNNNN.png: undistorted, cropped input frames at native resolution (RGB, 8 bit)",
            "size": [self.K.width, self.K.height],
            "intrinsics": self.K.to_dict(),
            "intrinsics_file": f"{FRAMES_DIR}/K.txt",
            "depth": "frames/depth/NNNNNN.npy: float32 depth at the model resolution, 0 = invalid",
            "sky": "frames/sky/NNNNNN.png: 255 = sky (left out of the cloud), model resolution",
            "depth_size": [w, h],
            "depth_intrinsics": self.pre.K.to_dict(),
            "count": len(self.frames),
            "frames": self.frames,
        }

    def close(self) -> None:
        self.staged.discard()


@dataclass
class SavedRun:
    """A reconstruct run folder with saved frames: ``K`` (3, 3) of the saved images (``size`` (w, h)), ``K_depth``
    of the depth maps (``depth_size``), ``frames`` (run.json entries), their camera-to-world ``poses`` (F, 4, 4),
    ``units`` ("meters" / "relative"), fusion ``max_depth`` / ``edge_ratio``, and ``run`` (the whole run.json)."""

    path: Path
    run: dict
    K: np.ndarray
    size: tuple[int, int]
    K_depth: np.ndarray
    depth_size: tuple[int, int]
    frames: list[dict]
    poses: np.ndarray
    units: str
    max_depth: float
    edge_ratio: float

    def image_path(self, i: int) -> Path:
        return self.path / FRAMES_DIR / f"{self.frames[i]['name']}.png"

    def depth_path(self, i: int) -> Path:
        return self.path / FRAMES_DIR / "depth" / f"{self.frames[i]['name']}.npy"

    def image(self, i: int) -> np.ndarray:
        """Saved frame ``i``: (h, w, 3) uint8 RGB."""
        return read_rgb(self.image_path(i))

    def depth(self, i: int) -> np.ndarray:
        """Depth of saved frame ``i`` at the model resolution: (h', w') float32, 0 = invalid."""
        try:
            return np.load(self.depth_path(i), allow_pickle=False).astype(np.float32)
        except (OSError, ValueError) as exc:
            raise DlnetError(f"cannot read {self.depth_path(i)}: {exc}") from None


def _read_run_json(path: Path) -> dict:
    if not path.is_dir():
        raise DlnetError(f"run folder {path} does not exist" if not path.exists() else f"{path} is not a folder")
    try:
        run = json.loads((path / "run.json").read_text())
    except FileNotFoundError:
        raise DlnetError(f"{path} is not a dlnet reconstruct run (no run.json)") from None
    except (OSError, ValueError) as exc:
        raise DlnetError(f"cannot read {path / 'run.json'}: {exc}") from None
    if not isinstance(run, dict) or run.get("command") != "reconstruct":
        raise DlnetError(f"{path} is not a dlnet reconstruct run (run.json is not from `dlnet reconstruct`)")
    return run


def _intrinsics(d: dict) -> np.ndarray:
    return Intrinsics(d["fx"], d["fy"], d["cx"], d["cy"]).K


def load_saved_run(path: str | Path) -> SavedRun:
    """Read a ``dlnet reconstruct --save-frames`` run folder; one-line DlnetError when it is not a run, has no saved
    frames, or misses a file."""
    path = Path(path)
    run = _read_run_json(path)
    saved = run.get("saved_frames")
    if not saved or not saved.get("frames"):
        raise DlnetError(f"run {path} has no saved frames: rerun `dlnet reconstruct` with --save-frames")
    frames = saved["frames"]
    poses = read_trajectory_kitti(path / "trajectory_kitti.txt")  # DlnetError when missing or malformed
    try:
        positions = [int(f["position"]) for f in frames]
    except (KeyError, TypeError, ValueError):
        raise DlnetError(f"run {path}: run.json's saved_frames is malformed (frame positions)") from None
    if max(positions) >= len(poses):
        raise DlnetError(f"run {path}: trajectory_kitti.txt has {len(poses)} poses, saved frames need "
                         f"{max(positions) + 1}")
    try:
        out = SavedRun(
            path=path, run=run, K=_intrinsics(saved["intrinsics"]), size=tuple(saved["size"]),
            K_depth=_intrinsics(saved["depth_intrinsics"]), depth_size=tuple(saved["depth_size"]), frames=frames,
            poses=poses[positions], units=run.get("units", "relative"),
            max_depth=float(run.get("options", {}).get("max_depth", 40.0)),
            edge_ratio=float(run.get("options", {}).get("edge_ratio", 0.25)),
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise DlnetError(f"run {path}: run.json's saved_frames is malformed ({type(exc).__name__}: {exc})") from None
    missing = [p for i in range(len(frames)) for p in (out.image_path(i), out.depth_path(i)) if not p.is_file()]
    if missing:
        raise DlnetError(f"run {path} misses {len(missing)} saved frame file(s), e.g. {missing[0]}")
    return out
