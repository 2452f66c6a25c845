"""Sky supervision, the moving-object / loss / outlier masks of the photometric term, the supervised-only loss:
hand-computed values on tiny tensors."""

from __future__ import annotations

import pytest
import torch

from dlnet_cli.config import TrainConfig
from dlnet_cli.errors import DlnetError
from dlnet_cli.geometry.se3 import pose_from_axis_angle
from dlnet_cli.train.losses import (
    LossWeights,
    outlier_inliers,
    photometric_weight,
    reconstruction_loss,
    sky_loss,
    total_loss,
)

B, H, W = 2, 8, 12
L1_ONLY = dict(ssim_weight=0.0, automask=False, beta_3dgs=0.0, smooth_weight=0.0)


def _K() -> torch.Tensor:
    return torch.tensor([[10.0, 0, (W - 1) / 2], [0, 10.0, (H - 1) / 2], [0, 0, 1]]).expand(B, 3, 3)


def _identity_poses() -> list[torch.Tensor]:
    return [pose_from_axis_angle(torch.zeros(B, 3), torch.zeros(B, 3))] * 2


def _snippet_with_patch() -> torch.Tensor:
    """Target 0.2 everywhere; both sources equal to it except a 3x4 patch (rows 2-4, cols 3-6) at 0.7: with the
    identity pose, the L1 error is 0.5 on the patch and 0 elsewhere."""
    frames = torch.full((B, 3, 3, H, W), 0.2)
    frames[:, [0, 2], :, 2:5, 3:7] = 0.7
    return frames


def test_sky_loss_by_hand():
    disp = torch.tensor([0.1, 0.2, 0.3, 0.6]).view(1, 1, 2, 2)
    sky = torch.tensor([True, False, True, False]).view(1, 1, 2, 2)
    assert float(sky_loss(disp, sky)) == pytest.approx((0.1 + 0.3) / 2)
    assert float(sky_loss(disp, torch.zeros_like(sky))) == 0.0


def test_sky_supervision_total_by_hand():
    """Supervised-only loss (no photometric terms, no poses): W x mean(disp over sky) per scale, summed; the scale-3
    disparity is constant, so its upsampled sky mean is that constant."""
    d0 = torch.linspace(0.05, 0.95, B * H * W).view(B, 1, H, W)
    d3 = torch.full((B, 1, 1, 2), 0.4)
    sky = torch.zeros(B, 1, H, W, dtype=torch.bool)
    sky[0, :, :3] = True  # sample 0: top 3 rows; sample 1: no sky
    w = LossWeights(photometric=False, sky_supervision=0.25)
    frames = torch.rand(B, 3, 3, H, W)
    total, terms = total_loss({0: d0, 3: d3}, [], frames, _K(), w, 0.1, 100.0, sky=sky)
    expect = 0.25 * (float(d0[0, 0, :3].mean()) + 0.4)
    assert float(total) == pytest.approx(expect, rel=1e-6)
    assert set(terms) == {"sky", "total"}
    assert w.active_terms() == ["sky_supervision"]
    # the gradient pushes sky disparity down (depth -> max_depth) and leaves the other pixels alone
    d = d0.clone().requires_grad_(True)
    total_loss({0: d}, [], frames, _K(), w, 0.1, 100.0, sky=sky)[0].backward()
    assert torch.all(d.grad[sky] > 0) and torch.all(d.grad[~sky] == 0)


def test_moving_pixels_leave_the_photometric_term():
    frames = _snippet_with_patch()
    disp = {0: torch.full((B, 1, H, W), 0.5)}
    w = LossWeights(**L1_ONLY)
    base, _ = total_loss(disp, _identity_poses(), frames, _K(), w, 0.1, 100.0)
    assert float(base) == pytest.approx(0.5 * 12 / (H * W), rel=1e-5)  # mean over all pixels
    moving = torch.zeros(B, 1, H, W, dtype=torch.bool)
    moving[:, :, 2:5, 3:7] = True  # the moving car is the patch
    masked, _ = total_loss(disp, _identity_poses(), frames, _K(), w, 0.1, 100.0, photo_mask=photometric_weight(moving))
    assert float(masked) == pytest.approx(0.0, abs=1e-6)
    moving[:, :, 2:5, 3:5] = False  # half of the patch moving: mean over the 96 - 6 kept pixels
    half, _ = total_loss(disp, _identity_poses(), frames, _K(), w, 0.1, 100.0, photo_mask=photometric_weight(moving))
    assert float(half) == pytest.approx(0.5 * 6 / (H * W - 6), rel=1e-5)


def test_loss_mask_weights_the_photometric_term():
    frames = _snippet_with_patch()
    disp = {0: torch.full((B, 1, H, W), 0.5)}
    w = LossWeights(**L1_ONLY)
    loss_mask = torch.ones(B, 1, H, W)
    loss_mask[:, :, 2:5, 3:7] = 0.25
    loss_mask[1, :, 0] = 0.0  # sample 1 ignores its first row
    got, _ = total_loss(
        disp, _identity_poses(), frames, _K(), w, 0.1, 100.0, photo_mask=photometric_weight(None, loss_mask)
    )
    expect = (2 * 12 * 0.25 * 0.5) / float(loss_mask.sum())
    assert float(got) == pytest.approx(expect, rel=1e-5)
    # the moving mask and the loss mask multiply
    moving = torch.zeros(B, 1, H, W)
    moving[:, :, 2:5, 3:7] = 1.0
    assert torch.equal(photometric_weight(moving, loss_mask), (1 - moving) * loss_mask)
    assert photometric_weight(None, None) is None


def test_outlier_mask_by_hand():
    e = torch.tensor([0.1, 0.2, 0.3, 0.4, 5.0, 0.2]).view(1, 1, 2, 3)
    # median (torch.median: lower middle of 6 values) = 0.2; K = 3 -> keep e <= 0.6
    assert outlier_inliers(e, 3.0).flatten().tolist() == [1, 1, 1, 1, 0, 1]
    # sources 0.1 off the target everywhere (error 0.1), 4 pixels 0.5 off: K = 3 drops those 4
    target = torch.full((B, 3, H, W), 0.5)
    src = torch.full_like(target, 0.6)
    src[:, :, 0, :4] = 1.0
    loss, _ = reconstruction_loss(target, [src, src], None, 0.0)
    assert float(loss) == pytest.approx((0.1 * (H * W - 4) + 0.5 * 4) / (H * W), rel=1e-5)
    loss_k, _ = reconstruction_loss(target, [src, src], None, 0.0, outlier=3.0)
    assert float(loss_k) == pytest.approx(0.1, rel=1e-5)
    # through total_loss (LossWeights.outlier_mask), with the identity pose
    frames = torch.stack([src, target, src], 1)
    w = LossWeights(**L1_ONLY, outlier_mask=3.0)
    t, _ = total_loss({0: torch.full((B, 1, H, W), 0.5)}, _identity_poses(), frames, _K(), w, 0.1, 100.0)
    assert float(t) == pytest.approx(0.1, rel=1e-5)
    assert "outlier_mask" in w.active_terms()


def test_supervised_only_config():
    with pytest.raises(DlnetError, match="--depth-supervision"):
        TrainConfig(photometric=False)
    with pytest.raises(DlnetError):
        TrainConfig(sky_supervision=-1.0)
    cfg = TrainConfig(photometric=False, depth_supervision=1.0, sky_supervision=0.1, outlier_mask=2.0)
    w = LossWeights.from_train_config(cfg)
    assert (w.photometric, w.sky_supervision, w.outlier_mask) == (False, 0.1, 2.0)
    assert w.active_terms() == ["depth_supervision_silog", "sky_supervision"]
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg
