"""Synth v2 ground truth in training: sky / moving masks through sources, augmentation and batches; distorted
frames with undistorted GT; the trainer's masks, ``extra_loss`` hook and supervised-only mode; exact resume."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from torch.utils.data import default_collate

import dlnet_cli.train.trainer as trainer_mod
from dlnet_cli.config import ModelConfig, TrainConfig
from dlnet_cli.inference.preprocess import Preprocessor
from dlnet_cli.io.intrinsics import load_intrinsics
from dlnet_cli.train.checkpoints import find_checkpoint
from dlnet_cli.train.dataset import build_dataset
from dlnet_cli.train.trainer import Trainer

W, H = 96, 64
K_LINE = "60 60 47.5 31.5\n"
SKY_ROWS = 20  # rows 0..19 of the (undistorted) GT are sky


def _v2_drive(path: Path, n: int = 5, dist: str | None = None, seed: int = 0) -> Path:
    """A hand-made synth v2 drive folder: panning texture frames, K.txt (+ dist line), gt/depth (0 = sky; value
    5 + 0.1 v + 0.01 u, unique per pixel), gt/sky (top SKY_ROWS rows), gt/moving (a 10x8 box moving 4 px a frame)."""
    for sub in ("frames", "gt/depth", "gt/sky", "gt/moving"):
        (path / sub).mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    base = cv2.GaussianBlur((rng.random((H, W + 4 * n, 3)) * 255).astype(np.uint8), (5, 5), 0)
    v, u = np.mgrid[0:H, 0:W].astype(np.float32)
    for i in range(n):
        name = f"{i:06d}"
        cv2.imwrite(str(path / "frames" / f"{name}.png"), base[:, 2 * i : 2 * i + W])
        sky = v < SKY_ROWS
        np.save(path / "gt" / "depth" / f"{name}.npy", np.where(sky, 0.0, 5 + 0.1 * v + 0.01 * u).astype(np.float32))
        cv2.imwrite(str(path / "gt" / "sky" / f"{name}.png"), sky.astype(np.uint8) * 255)
        moving = np.zeros((H, W), np.uint8)
        moving[30:38, 10 + 4 * i : 20 + 4 * i] = 255
        cv2.imwrite(str(path / "gt" / "moving" / f"{name}.png"), moving)
    (path / "K.txt").write_text(K_LINE + (f"dist {dist}\n" if dist else ""))
    return path


def _ref(drive: Path, kind: str, i: int, size: tuple[int, int]) -> np.ndarray:
    """GT of frame i through the training preprocessing (crop + nearest resize) by hand."""
    pre = Preprocessor((W, H), size, load_intrinsics(drive / "K.txt"))
    if kind == "depth":
        return pre.depth_to_model(np.load(drive / "gt" / "depth" / f"{i:06d}.npy"))
    m = cv2.imread(str(drive / "gt" / kind / f"{i:06d}.png"), cv2.IMREAD_GRAYSCALE)
    return pre.depth_to_model((m > 127).astype(np.float32)) > 0.5


def test_masks_in_items_batches_and_flips(tmp_path, make_sequence):
    drive = _v2_drive(tmp_path / "drive")
    size = (48, 32)
    ds = build_dataset([drive], size, augment=False)
    assert ds.has_sky and ds.has_depth and len(ds) == 3
    it = ds[1]  # frames 1, 2, 3
    sky, depth = it["sky"][0].numpy(), it["depth"][0].numpy()
    assert it["sky"].dtype == torch.bool and it["sky"].shape == (1, 32, 48) and bool(it["has_sky"])
    assert np.array_equal(sky, _ref(drive, "sky", 2, size)) and sky[:10].all() and not sky[10:].any()
    assert np.array_equal(sky, depth == 0)  # the same nearest-neighbour sampling as the depth
    assert it["moving"].shape == (3, 1, 32, 48) and bool(it["has_moving"])
    for k, i in enumerate((1, 2, 3)):
        assert np.array_equal(it["moving"][k, 0].numpy(), _ref(drive, "moving", i, size))
    # flips: the masks follow the frames and the depth; the rest is unchanged
    aug = build_dataset([drive], size, augment=True, seed=7)
    seen = set()
    for epoch in range(12):
        a = aug[(epoch, 1)]
        flipped = torch.equal(a["frames"], it["frames"].flip(-1))
        assert flipped or torch.equal(a["frames"], it["frames"])
        flip = (lambda x: x.flip(-1)) if flipped else (lambda x: x)
        for key in ("sky", "moving", "depth"):
            assert torch.equal(a[key], flip(it[key])), key
        assert torch.equal(a["sky"], aug[(epoch, 1)]["sky"])  # a function of (seed, epoch, index)
        seen.add(flipped)
    assert seen == {True, False}
    # no masks: zeros, has_sky False; collated shapes
    plain = build_dataset([make_sequence(tmp_path / "seq", n=4)], size, augment=False)
    p = plain[0]
    assert not bool(p["has_sky"]) and not p["sky"].any() and not p["moving"].any() and not plain.has_sky
    batch = default_collate([ds[0], ds[1]])
    assert batch["sky"].shape == (2, 1, 32, 48) and batch["moving"].shape == (2, 3, 1, 32, 48)
    assert batch["has_sky"].tolist() == [True, True]


def _distort(img: np.ndarray, K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """What the lens (K, dist) records of ``img``, the undistorted image that OpenCV's undistortion makes (camera
    ``getOptimalNewCameraMatrix(alpha=0)``, as in synth v2): sample img at each recorded pixel's undistorted
    position."""
    new_K = cv2.getOptimalNewCameraMatrix(K, dist, (W, H), 0, (W, H))[0]
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    pts = np.stack([u.ravel(), v.ravel()], 1)[:, None]
    und = cv2.undistortPoints(pts, K, dist, None, new_K).reshape(H, W, 2).astype(np.float32)
    return cv2.remap(img, und[..., 0], und[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT_101)


@pytest.mark.parametrize("k1", [-0.25, 0.3])
def test_distorted_frames_and_undistorted_gt_line_up(tmp_path, k1):
    """frames/ distorted (barrel k1 = -0.25: OpenCV's undistorted camera keeps K; pincushion k1 = 0.3: it zooms to
    fx 71.5), GT for the undistorted image (synth v2's convention): "sky" above row 12 and in the 14 / 10 columns at
    either side, bright in that image. After training's undistortion the bright pixels of the frame and the GT sky
    mask coincide up to boundary pixels; remapping the GT as if it were distorted (the 7-Scenes path) misses
    hundreds."""
    drive = _v2_drive(tmp_path / "drive", n=3, dist=f"{k1} 0 0 0")
    K = np.array([[60.0, 0, 47.5], [0, 60.0, 31.5], [0, 0, 1]])
    v, u = np.mgrid[0:H, 0:W]
    sky_pin = (v < 12) | (u < 14) | (u >= W - 10)
    pinhole = np.where(sky_pin[..., None], 230, 30).astype(np.uint8).repeat(3, 2)
    for i in range(3):
        cv2.imwrite(str(drive / "frames" / f"{i:06d}.png"), _distort(pinhole, K, np.array([k1, 0, 0, 0])))
        cv2.imwrite(str(drive / "gt" / "sky" / f"{i:06d}.png"), sky_pin.astype(np.uint8) * 255)
        np.save(drive / "gt" / "depth" / f"{i:06d}.npy", np.where(sky_pin, 0, 5 + 0.01 * u).astype(np.float32))
    it = build_dataset([drive], (W, H), augment=False)[0]
    bright = it["frames"][1].mean(0).numpy() > 0.5
    sky = it["sky"][0].numpy()
    wrong = _ref(drive, "sky", 1, (W, H))  # the GT pushed through the frames' undistortion remap
    assert bright.sum() > 1000
    assert (bright ^ sky).sum() <= 10, (bright ^ sky).sum()  # measured: 1 (k1 -0.25), 0 (k1 0.3)
    assert (bright ^ wrong).sum() >= 300, (bright ^ wrong).sum()  # measured: 782, 484
    # the depth follows the same resampling: 0 exactly on the sky
    assert np.array_equal(it["depth"][0].numpy() == 0, sky)


def _trainer(drive: Path, tiny: dict, out: Path, **cfg) -> Trainer:
    tcfg = TrainConfig(batch=2, epochs=1, seed=1, **cfg)
    ds = build_dataset([drive], (64, 32), augment=True, seed=1)
    return Trainer(ModelConfig(**tiny), tcfg, ds, out, workers=0)


def test_trainer_masks_and_extra_loss_hook(tmp_path, tiny, monkeypatch):
    drive = _v2_drive(tmp_path / "drive")
    tr = _trainer(drive, tiny, tmp_path / "run", sky_supervision=0.5, depth_supervision=0.1)
    batch = default_collate([tr.dataset[(0, 0)], tr.dataset[(0, 1)]])
    batch["loss_mask"] = torch.rand(2, 1, 32, 64)
    seen: dict = {}
    real = trainer_mod.total_loss

    def spy(*args, **kw):
        seen.update(kw)
        return real(*args, **kw)

    monkeypatch.setattr(trainer_mod, "total_loss", spy)
    base, terms = tr.compute_loss(batch)
    assert torch.equal(seen["photo_mask"], (1 - batch["moving"][:, 1].float()) * batch["loss_mask"])
    assert torch.equal(seen["sky"], batch["sky"]) and bool(seen["sky"].any())
    assert {"recons", "silog", "sky", "total"} <= set(terms)
    calls = []

    def extra(b, disps, poses):
        calls.append((b is batch, sorted(disps), len(poses)))
        return 3 * disps[0].mean(), {"mean_disp": disps[0].mean()}

    tr.extra_loss = extra
    loss, terms2 = tr.compute_loss(batch)
    assert calls == [(True, [0, 3], 2)]
    assert float(loss.detach()) == pytest.approx(float(base.detach()) + 3 * float(terms2["mean_disp"]), rel=1e-6)
    assert float(terms2["extra"]) == pytest.approx(3 * float(terms2["mean_disp"]), rel=1e-6)
    assert float(terms2["total"]) == pytest.approx(float(loss.detach()))
    loss.backward()  # the hook's term carries gradients


def test_supervised_only_skips_the_pose_net(tmp_path, tiny):
    drive = _v2_drive(tmp_path / "drive")
    tr = _trainer(drive, tiny, tmp_path / "run", photometric=False, depth_supervision=1.0, sky_supervision=0.5)

    def no_pose(*_):
        raise AssertionError("the pose net ran")

    tr.pose_ddp.forward = no_pose
    pose0 = [p.detach().clone() for p in tr.pose_net.parameters()]
    depth0 = [p.detach().clone() for p in tr.depth_net.parameters()]
    terms = tr.train_step(default_collate([tr.dataset[(0, 0)], tr.dataset[(0, 1)]]))
    assert set(terms) == {"silog", "sky", "total"}
    assert terms["total"] == pytest.approx(terms["silog"] + 0.5 * terms["sky"], rel=1e-5)
    assert all(torch.equal(a, b) for a, b in zip(pose0, tr.pose_net.parameters(), strict=True))
    assert any(not torch.equal(a, b) for a, b in zip(depth0, tr.depth_net.parameters(), strict=True))


@pytest.mark.slow
def test_v2_run_resumes_exactly(tmp_path, tiny):
    """Sky supervision, moving masks and the outlier mask: stopped after step 2 and resumed = uninterrupted."""
    drive = _v2_drive(tmp_path / "drive", n=7)
    cfg = dict(sky_supervision=0.5, depth_supervision=0.1, outlier_mask=3.0, checkpoint_every=100)
    ref = _trainer(drive, tiny, tmp_path / "ref", **cfg)
    assert ref.fit().step == 2 and ref.steps_per_epoch == 2

    def stop_at_1(tr, rec):
        if tr.step == 1:
            tr.stop_reason = "test"

    out = tmp_path / "run"
    assert _trainer(drive, tiny, out, **cfg).fit(on_step=stop_at_1).step == 1
    t2 = _trainer(drive, tiny, out, **cfg)
    t2.load_checkpoint(find_checkpoint(out))
    assert t2.fit().step == 2
    for a, b in zip(ref.depth_net.state_dict().values(), t2.depth_net.state_dict().values(), strict=True):
        assert torch.equal(a, b)
    state = json.loads((find_checkpoint(out) / "state.json").read_text())
    assert state["train_config"]["sky_supervision"] == 0.5 and state["train_config"]["outlier_mask"] == 3.0
    assert {"sky_supervision", "outlier_mask"} <= set(state["loss_terms"])
    log = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
    assert all("sky" in r for r in log if "loss" in r)


@pytest.mark.slow
def test_cli_sky_supervision_and_no_photometric(tmp_path, tiny_opts, run_dlnet):
    drive = _v2_drive(tmp_path / "drive")
    out = tmp_path / "run"
    common = [str(drive), *tiny_opts, "--batch", "1", "--workers", "0", "--max-steps", "1", "--quiet"]
    p = run_dlnet("train", *common, "--out", str(out), "--no-photometric", "--depth-supervision", "1",
                  "--sky-supervision", "0.5", cwd=tmp_path)  # fmt: skip
    assert p.returncode == 0, p.stderr
    run = json.loads((out / "run.json").read_text())
    assert run["train_config"]["photometric"] is False and run["train_config"]["sky_supervision"] == 0.5
    assert run["loss_terms"] == ["depth_supervision_silog", "sky_supervision"]
    p = run_dlnet("train", *common, "--out", str(tmp_path / "x"), "--no-photometric", cwd=tmp_path)
    assert p.returncode == 2 and "--depth-supervision" in p.stderr and len(p.stderr.strip().splitlines()) == 1
