"""Closed-form start of the pose network's last layer on the video's two-view poses (and GPS steps).

The bundled pose network barely rotates (0.1 degrees a frame where a real KITTI turn has 2.7) and its outputs are
``0.01 * mean_(h, w)(W z + b)`` (z: the LayerNorm-ed tokens of the last 1x1 SSMLP), so Adam would need thousands of
steps to move them by the turn. But they are linear in the rows of W and b: with ``f = mean z`` (C,) of each
training snippet (the frames as given and flipped, as the augmentation shows them), each of the 12 outputs (frames
prev / next x axis-angle / translation) is a ridge regression towards the targets the video proves
(:mod:`~dlnet_cli.adapt.track_poses`: axis-angle of R; translation = the unit direction times the GPS meters of the
step where known, else times the network's own translation length), pulled to the current row:
``w = argmin sum_i (w f_i + b - y_i)^2 + lam ‖w - w_0‖^2``, ``lam = alpha * mean_c var(f_c) * N``, alpha per row
chosen from ``ALPHAS`` by 5-fold cross-validation over the snippets (interleaved). Sides without a kept two-view
pose take no part. The fit is made only where the video shows the network wrong: a median rotation error on the
training snippets of at least ``MIN_ERROR_DEG`` on average, or with GPS a median step length error of at least
``MIN_LENGTH_ERROR`` (a straight drive without GPS leaves the network as it is). Only the DLNet pose
decoder on snippets is fitted; other networks are left as they are. After a
fit the pose network's layers below the head are frozen for the run (the fitted rows hold for their features only:
a few Adam steps on the encoder undo them); the head itself goes on learning from the losses.
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F
from torch.utils.data import default_collate

from dlnet_cli.adapt.track_poses import flip_pose_record
from dlnet_cli.models.decoders import DLPoseDecoder
from dlnet_cli.train.dataset import SnippetDataset
from dlnet_cli.train.trainer import Trainer

ALPHAS = (1e-3, 1e-2, 1e-1, 1.0, 10.0)
FOLDS = 5
MIN_ERROR_DEG = 0.5
MIN_LENGTH_ERROR = 0.02


def _length_error(out: np.ndarray, steps: np.ndarray, min_step: float = 0.05) -> float | None:
    """``median |‖t‖ / d - 1|`` of the outputs (N, 2, 6) against the step lengths (N, 2) where known and above
    ``min_step`` (GPS meters: 5 cm); None if none."""
    ok = np.isfinite(steps) & (steps > min_step)
    if not ok.any():
        return None
    return round(float(np.median(np.abs(np.linalg.norm(out[..., 3:], axis=-1)[ok] / steps[ok] - 1))), 4)


@torch.no_grad()
def head_features(trainer: Trainer, dataset: SnippetDataset, flip: bool, batch: int = 8) -> tuple[np.ndarray, ...]:
    """(f (N, C), outputs (N, 2, 6)) float64 of every snippet of ``dataset`` (un-augmented; mirrored with ``flip``):
    the mean LayerNorm-ed token of the last layer and the pose network's output (axis-angle, translation)."""
    net = trainer.pose_net
    head = net.decoder.out
    captured: list[torch.Tensor] = []
    hook = head.register_forward_pre_hook(lambda m, args: captured.append(args[0].detach()))
    feats, outs = [], []
    net.eval()
    try:
        for i in range(0, len(dataset), batch):
            inp = default_collate([dataset[j] for j in range(i, min(i + batch, len(dataset)))])["inputs"]
            inp = inp.flip(-1) if flip else inp
            captured.clear()
            out = net(inp.reshape(len(inp), 9, *inp.shape[-2:]).to(trainer.device)).float()
            z = F.layer_norm(captured[0].float(), (head.d_in,), head.norm.weight, head.norm.bias, head.norm.eps)
            feats.append(z.mean(dim=(1, 2)).double().cpu())
            outs.append(out.double().cpu())
    finally:
        hook.remove()
    return torch.cat(feats).numpy(), torch.cat(outs).numpy()


def _axis_angle(R: np.ndarray) -> np.ndarray:
    """(M, 3, 3) rotations -> (M, 3) axis-angle (radians)."""
    from kornia.geometry.conversions import rotation_matrix_to_axis_angle

    return rotation_matrix_to_axis_angle(torch.from_numpy(np.ascontiguousarray(R, np.float32))).double().numpy()


def head_targets(records: np.ndarray, outputs: np.ndarray, steps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Targets (N, 2, 6) of the network's outputs and their mask (N, 2) from the two-view ``records`` (N, 2, 13),
    the network's ``outputs`` (N, 2, 6) and GPS meters ``steps`` (N, 2) (NaN = unknown; see the module doc)."""
    ok = records[..., 0] > 0.5
    aa = _axis_angle(records[..., 1:10].reshape(-1, 3, 3)).reshape(-1, 2, 3)
    length = np.where(np.isfinite(steps), steps, np.linalg.norm(outputs[..., 3:], axis=-1))
    return np.concatenate([aa, length[..., None] * records[..., 10:13]], axis=-1), ok


def ridge_row(f: np.ndarray, y: np.ndarray, w0: np.ndarray, alpha: float) -> tuple[np.ndarray, float]:
    """``argmin_(w, b) sum (w f_i + b - y_i)^2 + lam ‖w - w0‖^2`` for f (N, C), y (N,), w0 (C,); lam = ``alpha *
    N * mean_c var(f_c)``; (w (C,), b)."""
    fm, ym = f.mean(0), y.mean()
    fc, yc = f - fm, y - ym
    lam = alpha * float((fc**2).sum()) / f.shape[1]
    w = np.linalg.solve(fc.T @ fc + lam * np.eye(f.shape[1]), fc.T @ yc + lam * w0)
    return w, float(ym - w @ fm)


def cv_alpha(
    f: np.ndarray, y: np.ndarray, groups: np.ndarray, w0: np.ndarray, alphas: tuple[float, ...] = ALPHAS
) -> float:
    """The alpha of ``alphas`` with the least held-out squared error over ``FOLDS`` interleaved folds of
    ``groups`` (the last one when no fold can be held out)."""
    folds = groups % FOLDS
    best, best_err = alphas[-1], math.inf
    for alpha in alphas:
        err = 0.0
        for k in range(FOLDS):
            test = folds == k
            if test.all() or not test.any():
                continue
            w, b = ridge_row(f[~test], y[~test], w0, alpha)
            err += float(((f[test] @ w + b - y[test]) ** 2).sum())
        if err < best_err:
            best, best_err = alpha, err
    return best


def _rotation_errors_deg(out: np.ndarray, target: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """Angles (M,) in degrees between the axis-angles ``out`` and ``target`` (N, 2, 3) on the kept sides."""
    from kornia.geometry.conversions import axis_angle_to_rotation_matrix

    a = axis_angle_to_rotation_matrix(torch.from_numpy(out[ok].astype(np.float32)))
    b = axis_angle_to_rotation_matrix(torch.from_numpy(target[ok].astype(np.float32)))
    c = ((a.transpose(1, 2) @ b).diagonal(dim1=1, dim2=2).sum(-1) - 1) / 2
    return np.degrees(np.arccos(np.clip(c.numpy(), -1, 1)))


def _summary(errors: np.ndarray) -> dict[str, float]:
    return {"mean": round(float(errors.mean()), 4), "median": round(float(np.median(errors)), 4)}


@torch.no_grad()
def fit_pose_head(
    trainer: Trainer,
    dataset: SnippetDataset,
    records: dict[int, np.ndarray],
    steps: np.ndarray,
    alphas: tuple[float, ...] = ALPHAS,
    min_error_deg: float = MIN_ERROR_DEG,
    min_length_error: float = MIN_LENGTH_ERROR,
    keep_unknown: bool = False,
    min_step: float = 0.05,
) -> dict:
    """Fit the last layer of ``trainer.pose_net`` in place (see the module doc) on the snippets of ``dataset``
    (un-augmented) with their two-view ``records`` (index -> (2, 13)), step lengths ``steps`` (N, 2) (GPS meters,
    or the network-unit lengths the video proves; NaN = unknown; the length check counts those above
    ``min_step``) and the ridge strengths ``alphas`` to choose from; with ``keep_unknown`` the sides without a kept
    two-view pose take part too, with the network's current outputs as targets (so a weakly pulled fit keeps them
    where they were); a record for run.json (mean / median rotation error on the sides with two-view poses before
    / after, degrees)."""
    dec = getattr(trainer.pose_net, "decoder", None)
    if not isinstance(dec, DLPoseDecoder) or trainer.model_cfg.pose_input != "snippet" or dec.num_frames != 2:
        return {"fitted": False, "reason": "only the DLNet snippet pose decoder is fitted"}
    rec = np.stack([records[i] for i in range(len(dataset))]).astype(np.float64)
    parts = []
    for flip in (False, True):
        f, out = head_features(trainer, dataset, flip)
        r = flip_pose_record(rec) if flip else rec
        y, ok = head_targets(r, out, steps)  # in the network's output units (after its x0.01)
        parts.append((f, out, y, ok))
    f = np.concatenate([p[0] for p in parts])
    out = np.concatenate([p[1] for p in parts])
    y = np.concatenate([p[2] for p in parts])
    ok = np.concatenate([p[3] for p in parts])
    groups = np.tile(np.arange(len(rec)), 2)
    if ok.sum(0).min() < 2 * FOLDS:
        return {"fitted": False, "reason": f"too few two-view poses ({int(ok.sum())} sides)"}
    errors = _rotation_errors_deg(out[..., :3], y[..., :3], ok)
    before = _summary(errors)
    length_err = _length_error(out, np.tile(steps, (2, 1)), min_step)
    if before["mean"] < min_error_deg and (length_err is None or length_err < min_length_error):
        return {
            "fitted": False,
            "agrees": True,
            "reason": f"the pose network agrees with the video (mean rotation error {before['mean']} < "
            f"{min_error_deg} deg, step length error {length_err})",
            "rotation_error_deg_before": before,
        }
    W, b = dec.out.fc.weight, dec.out.fc.bias
    W0 = W.detach().double().cpu().numpy()
    chosen: list[float] = []
    fit_ok, y_fit = (np.ones_like(ok), np.where(ok[..., None], y, out)) if keep_unknown else (ok, y)
    for row in range(12):
        fr, j = divmod(row, 6)
        use = fit_ok[:, fr]
        target = y_fit[use, fr, j] / 0.01  # the layer's units: before the network's x0.01
        alpha = cv_alpha(f[use], target, groups[use], W0[row], alphas)
        w, bias = ridge_row(f[use], target, W0[row], alpha)
        W[row] = torch.from_numpy(w).to(W)
        b[row] = torch.as_tensor(bias).to(b)
        chosen.append(alpha)
    for p in trainer.pose_net.parameters():  # the fitted rows hold only for these features: keep them
        p.requires_grad_(False)
    for p in (W, b):
        p.requires_grad_(True)
    after = 0.01 * (f @ W.detach().double().cpu().numpy().T + b.detach().double().cpu().numpy())
    after = after.reshape(-1, 2, 6)
    err_after = _rotation_errors_deg(after[..., :3], y[..., :3], ok)
    return {
        "fitted": True,
        "samples": int(len(f)),
        "sides": int(ok.sum()),
        "kept_as_they_were": int((fit_ok & ~ok).sum()),
        "alpha": chosen,
        "rotation_error_deg_before": before,
        "rotation_error_deg_after": _summary(err_after),
    }
