"""``dlnet export nerfstudio RUN_DIR OUT_DIR``: a reconstruct run with saved frames as a nerfstudio dataset
(:func:`export_nerfstudio`), written as a whole folder (temporary folder beside OUT_DIR, then renamed).

``OUT_DIR`` holds ``transforms.json``, ``images/NNNNNN.png`` (copies of the saved frames) and ``sparse_pc.ply`` (the
run's fused ``cloud.ply``, which ``splatfacto`` uses to initialise its Gaussians). ``transforms.json``:

* one camera for all frames: ``camera_model`` "OPENCV" (zero distortion: the frames are undistorted), ``fl_x``,
  ``fl_y``, ``cx``, ``cy``, ``w``, ``h`` at the saved frames' resolution. nerfstudio casts the ray of pixel ``i``
  through ``i + 0.5`` (the center of the top-left pixel at (0.5, 0.5)); the package puts it at 0, so
  ``cx = cx_package + 0.5`` (likewise cy);
* ``frames``: per frame ``file_path`` (relative to OUT_DIR) and ``transform_matrix``, the camera-to-world pose in
  the OpenGL camera convention (x right, y up, z backward: the camera looks along -z): the package's camera axes
  (x right, y down, z forward) with y and z flipped, ``c2w_gl = c2w @ diag(1, -1, -1, 1)``;
* ``ply_file_path``: ``sparse_pc.ply``, in the same world.

World = first camera (x right, y down, z forward), the run's units (meters with a scale source).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np

from dlnet_cli.errors import DlnetError
from dlnet_cli.io.staged import atomic_dir
from dlnet_cli.reconstruct.export_colmap import check_not_inside, copy_images
from dlnet_cli.reconstruct.saved_frames import SavedRun, load_saved_run

OPENCV_TO_OPENGL = np.diag([1.0, -1.0, -1.0, 1.0])
"""Right-multiplied onto a camera-to-world pose: camera axes x right, y down, z forward -> x right, y up, z back."""


def transforms_json(run: SavedRun, names: list[str], ply: str | None) -> dict:
    """The ``transforms.json`` of ``run`` (see the module docstring); ``names`` of the copied images."""
    (fx, _, cx), (_, fy, cy) = run.K[:2].tolist()
    w, h = run.size
    frames = [{"file_path": f"images/{name}", "transform_matrix": (pose @ OPENCV_TO_OPENGL).tolist(),
               "time": float(f["time"])} for name, pose, f in zip(names, run.poses, run.frames, strict=True)]
    out = {
        "camera_model": "OPENCV",
        "fl_x": fx, "fl_y": fy, "cx": cx + 0.5, "cy": cy + 0.5, "w": int(w), "h": int(h),
        "k1": 0.0, "k2": 0.0, "p1": 0.0, "p2": 0.0,
        "frames": frames,
    }
    if ply is not None:
        out["ply_file_path"] = ply
    out["dlnet"] = {"units": run.units, "world": "first camera: x right, y down, z forward",
                    "camera_convention": "OpenGL (transform_matrix = c2w @ diag(1, -1, -1, 1))",
                    "run": str(run.path)}
    return out


def export_nerfstudio(run_dir: str | Path, out_dir: str | Path, force: bool = False) -> dict:
    """Write the nerfstudio dataset of a ``--save-frames`` run into ``out_dir`` (see the module docstring).

    Returns ``images``, ``points`` (whether sparse_pc.ply was written), ``units``, ``warnings``. DlnetError
    (nothing written) for a folder that is not a run, a run without saved frames, or a non-empty ``out_dir``
    without ``force``.
    """
    run = load_saved_run(run_dir)
    check_not_inside(run.path, Path(out_dir))
    cloud = run.path / "cloud.ply"
    warnings = [] if run.units == "meters" else ["the run is in relative units (no --gps / --camera-height): so is "
                                                 "the export"]
    if not cloud.is_file():
        warnings.append(f"{cloud} is missing: no sparse_pc.ply (splatfacto then starts from random points)")
    with atomic_dir(out_dir, force) as tmp:
        names = copy_images(run, tmp / "images")
        ply = None
        if cloud.is_file():
            try:
                shutil.copyfile(cloud, tmp / "sparse_pc.ply")
            except OSError as exc:
                raise DlnetError(f"cannot copy {cloud}: {exc.strerror or exc}") from None
            ply = "sparse_pc.ply"
        text = json.dumps(transforms_json(run, names, ply), indent=2) + "\n"
        (tmp / "transforms.json").write_text(text)
    return {"images": len(names), "points": ply is not None, "units": run.units, "out": str(out_dir),
            "warnings": warnings}
