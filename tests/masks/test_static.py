"""The static mask found from the video, against synth v2's ground truth: IoU >= 0.9 with gt/static on drives with
a hood, a burnt-in timestamp and letterbox bars; under 1 % of a clean drive; the reflection stays out; a parked
camera gives only the bars; a user's mask of the wrong size or all black is a one-line error."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from dlnet_cli.errors import DlnetError
from dlnet_cli.masks.static import letterbox, load_mask, mask_png, sample_frames, static_mask
from dlnet_cli.synth import SynthDrive
from dlnet_cli.synth.dashcam import DashcamSpec
from dlnet_cli.synth.spec import WorldSpec

SIZE = (416, 128)


def _drive(seed: int, dash: DashcamSpec, frames: int = 30) -> tuple[list[np.ndarray], np.ndarray | None]:
    """The recorded frames of a v2 drive (everything on: traffic, camera, lens, sensor, light) and its gt/static."""
    d = SynthDrive(seed=seed, frames=frames, size=SIZE, spec=replace(WorldSpec.v2("mixed"), dashcam=dash))
    out = [d.render_frame(i) for i in range(frames)]
    return [f.rgb for f in out], out[0].static


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / (a | b).sum())


@pytest.mark.parametrize("seed", [4, 7])
def test_hood_overlay_letterbox_iou_and_clean_drive(seed):
    rgb, gt = _drive(seed, DashcamSpec(hood=True, overlay=True, letterbox=True))
    found = static_mask(sample_frames(rgb, len(rgb)))
    assert found.frames == 30 and found.note is None
    assert _iou(found.mask, gt) >= 0.9, _iou(found.mask, gt)
    assert found.letterbox == (10, 10, 0, 0)  # 8 % of 128 rows, top and bottom
    clean, _ = _drive(seed, DashcamSpec())
    assert static_mask(clean).share < 0.01


def test_reflection_is_not_static_and_a_parked_camera_has_only_bars():
    rgb, gt = _drive(7, DashcamSpec(hood=True, reflection=True))
    found = static_mask(rgb)
    assert _iou(found.mask, gt) >= 0.85
    assert found.mask[: SIZE[1] // 2].mean() < 0.02  # the windshield's reflection stays out
    parked = [rgb[0]] * 6
    bars = np.zeros((SIZE[1], SIZE[0], 3), np.uint8)
    bars[12:-12] = rgb[0][12:-12]
    got = static_mask([bars] * 6)
    assert static_mask(parked).note.startswith("the camera hardly moves") and got.letterbox == (12, 12, 0, 0)
    assert got.mask.sum() == 2 * 12 * SIZE[0]


def test_letterbox_and_sampling():
    f = np.full((40, 60, 3), 120, np.uint8)
    f[:5], f[-3:], f[:, :2] = 0, 10, 0
    assert letterbox([f, f]) == (5, 3, 2, 0)
    assert len(sample_frames(iter([f] * 100), 100, n=32)) == 32 and len(sample_frames([f] * 5, 5)) == 5


def test_user_mask_convention_and_bad_masks(tmp_path):
    m = np.full((128, 416), 255, np.uint8)
    m[100:] = 0  # the hood
    cv2.imwrite(str(tmp_path / "ok.png"), m)
    static = load_mask(tmp_path / "ok.png", SIZE)
    assert static[100:].all() and not static[:100].any() and (mask_png(static) == m).all()
    cv2.imwrite(str(tmp_path / "small.png"), m[:64])
    cv2.imwrite(str(tmp_path / "black.png"), np.zeros_like(m))
    for name, why in [("small.png", "is 416x64, the video is 416x128"), ("black.png", "is all black"),
                      ("missing.png", "not an image")]:
        with pytest.raises(DlnetError, match=why) as err:
            load_mask(tmp_path / name, SIZE)
        assert "\n" not in str(err.value)


def test_a_clean_real_highway_clip_has_no_static_region(data_dir):
    """The real Udacity highway clip (no hood, no overlay): its uniform asphalt between lane lines that stand still
    on a straight road is still most of the time, but cars, dashes and shadows cross it: it is not static (it was
    27 % of the image without the passed-pixel test, and the road-plane scale then failed on every frame)."""
    cap = cv2.VideoCapture(str(data_dir / "udacity-lanelines" / "solidWhiteRight.mp4"))
    frames = []
    while True:
        ok, bgr = cap.read()
        if not ok:
            break
        frames.append(np.ascontiguousarray(bgr[..., ::-1]))
    cap.release()
    sm = static_mask(sample_frames(frames, len(frames)))
    assert sm.mask.mean() < 0.02
