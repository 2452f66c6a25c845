"""SSMLP, the soft-split MLP of DLNet: the reference Unfold -> LayerNorm -> Linear and the fused soft split
(one convolution with the LayerNorm folded in), its up-sampling forms for the decoders, and the token-layout helpers.

Feature maps use the *token layout* ``(B, H, W, C)`` (channels last, contiguous).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from dlnet_cli.errors import DlnetError

ACTIVATIONS = ("gelu", "relu", "elu")


def act_inplace(x: torch.Tensor, name: str | None) -> torch.Tensor:
    """Apply the activation, in place where the tensor is a fresh intermediate (no autograd needed)."""
    if name is None:
        return x
    if name == "gelu":
        return torch.ops.aten.gelu_(x) if not (x.requires_grad and torch.is_grad_enabled()) else F.gelu(x)
    if name == "relu":
        return torch.relu_(x) if not (x.requires_grad and torch.is_grad_enabled()) else torch.relu(x)
    if name == "elu":
        return F.elu(x, inplace=not (x.requires_grad and torch.is_grad_enabled()))
    if name == "sigmoid":
        return torch.sigmoid_(x) if not (x.requires_grad and torch.is_grad_enabled()) else torch.sigmoid(x)
    raise DlnetError(f"unknown activation {name!r}")


def out_size(size: int, kernel: int, stride: int, padding: int) -> int:
    """Soft-split output size floor((size - k + 2p) / s + 1)."""
    return (size - kernel + 2 * padding) // stride + 1


class SSMLP(nn.Module):
    """Soft split ``Unfold(k, s, p)`` -> LayerNorm(k*k*d_in) -> Linear(-> d_out) -> activation.

    Input and output in token layout: ``(B, H, W, d_in) -> (B, H', W', d_out)``.

    Two numerically equivalent paths share the same parameters (``norm``, ``fc``):

    * reference (``fused=False``): the literal Unfold -> LayerNorm -> Linear.
    * fused (``fused=True``): LayerNorm's affine is folded into the Linear, ``W' = W diag(gamma)``,
      ``b' = b + W beta``; with the rows of ``W'`` centred (``W'' = W' - rowmean(W')``) the numerator
      ``W'(p - mu) = W'' p`` is one dense k x k convolution of the (zero-padded) input. Two forms of the patch
      statistics (:meth:`stable_stats` picks): *fast* (eager float32; box filters of ``sum_c x`` and ``sum_c x^2``,
      ``var = E[x^2] - mu^2``, which cancels in flat patches with a large mean: ~6e-4 in disparity on real frames
      with saturated sky, about the 20 % of LL's time the stable form costs) and *stable* (exports, bf16 /
      autocast, float64; float32 flat patches stay within ~1e-6 of float64): the convolution runs on the per-pixel
      centred input ``x - m`` and the pixel means' share ``sum_j a_j (m_j - mu_P)`` (``a_j`` the tap sums of
      ``W''``) is added from the unfolded single-channel mean map; the patch variance comes from the per-pixel
      channel means / variances by the law of total variance (:func:`_patch_stats`), never as
      ``E[x^2] - mu^2`` (LayerNorm's eps inside the square root). The (B, L, k*k*d_in) patch tensor is never built.
    """

    def __init__(
        self,
        d_in: int,
        d_out: int,
        kernel: int = 1,
        stride: int = 1,
        padding: int = 0,
        act: str | None = "gelu",
        fused: bool = True,
    ) -> None:
        super().__init__()
        self.d_in, self.d_out = d_in, d_out
        self.kernel, self.stride, self.padding = kernel, stride, padding
        self.act_name = act
        self.fused = fused
        self.stable: bool | None = None  # None: auto (see stable_stats)
        dim = kernel * kernel * d_in
        self.norm = nn.LayerNorm(dim)
        self.fc = nn.Linear(dim, d_out)
        self._cache: tuple[tuple, torch.Tensor, torch.Tensor] | None = None

    def extra_repr(self) -> str:
        return (
            f"{self.d_in} -> {self.d_out}, k={self.kernel}, s={self.stride}, p={self.padding}, "
            f"act={self.act_name}, fused={self.fused}"
        )

    # -- reference ---------------------------------------------------------------------------------------------
    def forward_reference(self, x: torch.Tensor) -> torch.Tensor:
        """Literal Unfold -> LayerNorm -> Linear -> activation (``(B,H,W,C) -> (B,H',W',d_out)``)."""
        b, h, w, _ = x.shape
        k, s, p = self.kernel, self.stride, self.padding
        ho, wo = out_size(h, k, s, p), out_size(w, k, s, p)
        cols = F.unfold(x.permute(0, 3, 1, 2), kernel_size=k, stride=s, padding=p)  # (B, C*k*k, L)
        tokens = cols.transpose(1, 2)  # (B, L, C*k*k), channel-major patch vectors as nn.Unfold
        y = self.fc(self.norm(tokens))
        y = act_inplace(y, self.act_name)
        return y.reshape(b, ho, wo, self.d_out)

    # -- fused -------------------------------------------------------------------------------------------------
    def folded(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``(W'' (d_out, C, k, k), b' (d_out,))``: LN affine folded into the Linear, rows of W' centred.

        Computed on the fly (differentiable); cached while no gradient is needed and the parameters are unchanged.
        """
        params = (self.fc.weight, self.fc.bias, self.norm.weight, self.norm.bias)
        # inference tensors (created under inference_mode) have no version counter: no caching for them
        # (and none under torch.compile, which traces the fold itself: constant-folded with freezing)
        caching = (not torch.compiler.is_compiling()
                   and (not torch.is_grad_enabled() or not any(t.requires_grad for t in params))
                   and not any(t.is_inference() for t in params))
        key = tuple((t.data_ptr(), t._version, t.dtype, t.device) for t in params) if caching else ()
        if caching and self._cache is not None and self._cache[0] == key:
            return self._cache[1], self._cache[2]
        wf = self.fc.weight * self.norm.weight  # (O, D)
        bf = torch.addmv(self.fc.bias, self.fc.weight, self.norm.bias)
        wc = wf - wf.mean(dim=1, keepdim=True)
        k = self.kernel
        wc = wc.reshape(self.d_out, self.d_in, k, k).contiguous(memory_format=torch.channels_last)
        if caching:
            self._cache = (key, wc, bf)
        return wc, bf

    def stable_stats(self, x: torch.Tensor) -> bool:
        """Whether this call takes the numerically stable statistics: ``self.stable`` when set, else (auto) when
        exporting (ONNX: the runtimes must compute what eager computes, exactly), for any dtype but float32, and
        under autocast (bf16); eager / compiled float32 takes the fast box-filter form (~20 % faster for LL)."""
        if self.stable is not None:
            return self.stable
        return (torch.compiler.is_exporting() or x.dtype != torch.float32
                or torch.is_autocast_enabled(x.device.type))

    def forward_fused(self, x: torch.Tensor) -> torch.Tensor:
        """Fused soft split (exact reformulation of :meth:`forward_reference`; stable or fast statistics, see
        :meth:`stable_stats`)."""
        if self.kernel == 1:
            return self._pointwise(x)
        return self._fused_stable(x) if self.stable_stats(x) else self._fused_fast(x)

    def _pointwise(self, x: torch.Tensor) -> torch.Tensor:
        """A 1x1 soft split: per-token LayerNorm + Linear (strided subsampling first), the same in both forms."""
        s = self.stride
        if s != 1:
            x = x[:, ::s, ::s, :]
        y = F.linear(F.layer_norm(x, (self.d_in,), self.norm.weight, self.norm.bias, self.norm.eps),
                     self.fc.weight, self.fc.bias)
        return act_inplace(y, self.act_name)

    def forward_upcat(self, y: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        """``self(cat(upsample2(y), skip))`` for a 1x1 SSMLP without building the upsampled or concatenated map
        (``y (B, h, w, Cy)``, ``skip (B, 2h, 2w, Cs)`` -> ``(B, 2h, 2w, d_out)``)."""
        if not self.fused or self.kernel != 1 or self.stride != 1:
            return self(torch.cat((upsample2_tokens(y), skip), dim=-1))
        return self._upcat_stable(y, skip) if self.stable_stats(y) else self._upcat_fast(y, skip)

    def forward_up(self, z: torch.Tensor) -> torch.Tensor:
        """``self(upsample2(z))`` for a 3x3 / stride 1 / pad 1 SSMLP, computed at the low resolution (polyphase):
        ``(B, h, w, C) -> (B, 2h, 2w, d_out)``."""
        if not self.fused or (self.kernel, self.stride, self.padding) != (3, 1, 1):
            return self(upsample2_tokens(z))
        return self._up_stable(z) if self.stable_stats(z) else self._up_fast(z)

    # -- stable statistics ----------------------------------------------------------------------------------
    def _fused_stable(self, x: torch.Tensor) -> torch.Tensor:
        """Fused soft split (exact reformulation of :meth:`forward_reference`)."""
        k, s, p = self.kernel, self.stride, self.padding
        b = x.shape[0]
        wc, bf = self.folded()
        xc, mv = _center(x.contiguous())  # token layout; its NCHW view is channels-last (the fast oneDNN path)
        num = F.conv2d(xc.permute(0, 3, 1, 2), wc.to(xc.dtype), None, s, p).permute(0, 2, 3, 1)  # (B, H', W', O)
        _, ho, wo, o = num.shape
        var, dm = _patch_stats(mv, k, s, p)  # (B, L), (B, k*k, L)
        rstd = torch.rsqrt_(var.add_(self.norm.eps)).view(b, ho, wo, 1)
        # + sum_j a_j (m_j - mu_P), a_j = sum_c W''[:, c, j] (= sum_j a_j m_j, as sum_j a_j = 0), in the same op
        num = torch.baddbmm(num.reshape(b, ho * wo, o), dm.transpose(1, 2), _tap_sums(wc, dm.dtype).expand(b, -1, -1))
        y = torch.addcmul(bf.to(rstd.dtype), num.view(b, ho, wo, o), rstd).to(num.dtype)
        return act_inplace(y, self.act_name)

    def _upcat_stable(self, y: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        """``self(cat(upsample2(y), skip))`` for a 1x1 SSMLP without building the upsampled or concatenated map.

        ``y (B, h, w, Cy)``, ``skip (B, 2h, 2w, Cs)``. Exact: the Linear splits into the y part (computed at low
        resolution, then broadcast over each 2x2 block) and the skip part, both on values minus the y pixel mean
        ``m_y`` (the centred rows of ``W''`` make that shift free); the variance is the shifted two-group form
        ``(Cy v_y + sum_s (s - m_y)^2) / D - (sum_s (s - m_y) / D)^2``, whose subtraction removes at most the
        fraction ``Cs / D`` of the first term (no catastrophic cancellation).
        """
        b, h, w, cy = y.shape
        o, d = self.d_out, self.d_in
        wc, bf = self.folded()
        wc = wc.view(o, d)
        yc, sy = _center(y)  # (B, h, w, Cy) centred; (B, 2, h, w) pixel mean, variance
        my = sy[:, 0, :, None, :, None, None]  # (B, h, 1, w, 1, 1)
        sc = skip.to(my.dtype).unflatten(1, (h, 2)).unflatten(3, (w, 2)) - my  # (B, h, 2, w, 2, Cs)
        num = F.linear(sc.to(skip.dtype), wc[:, cy:].to(skip.dtype))
        num.add_(F.linear(yc, wc[:, :cy].to(yc.dtype))[:, :, None, :, None, :])
        s1 = sc.sum(-1).div_(d)  # (B, h, 2, w, 2)
        var = torch.add(_sumsq(sc, -1), sy[:, 1, :, None, :, None], alpha=cy).div_(d).addcmul_(s1, s1, value=-1.0)
        rstd = torch.rsqrt_(var.clamp_min_(0.0).add_(self.norm.eps)).reshape(b, 2 * h, 2 * w, 1)
        out = torch.addcmul(bf.to(rstd.dtype), num.view(b, 2 * h, 2 * w, o), rstd).to(num.dtype)
        return act_inplace(out, self.act_name)

    def _up_stable(self, z: torch.Tensor) -> torch.Tensor:
        """``self(upsample2(z))`` for a 3x3 / stride 1 / pad 1 SSMLP, computed at the low resolution (polyphase).

        Each of the four output phases of a 3x3 window on the nearest-upsampled map sees a 2x2 low-resolution
        window with row/column taps merged (phase 0: offsets -1 | 0 with kernel rows 0 | 1+2; phase 1: 0 | +1 with
        rows 0+1 | 2); zero padding maps to zero padding. The statistics and the pixel means' share of the
        numerator come from the upsampled single-channel mean / variance maps. Exact; ``(B, h, w, C) ->
        (B, 2h, 2w, d_out)``.
        """
        b, h, w, _ = z.shape
        o = self.d_out
        wc, bf = self.folded()
        wp = _polyphase_3x3(wc)  # (4*O, C, 3, 3), output channel = (2a + b) * O + o
        zc, mv = _center(z.contiguous())
        num = F.conv2d(zc.permute(0, 3, 1, 2), wp.to(zc.dtype), None, 1, 1).permute(0, 2, 3, 1)  # (B, h, w, 4*O)
        var, dm = _patch_stats(F.interpolate(mv, scale_factor=2.0, mode="nearest"), 3, 1, 1)  # (B, 4hw), (B, 9, 4hw)

        def phases(t: torch.Tensor) -> torch.Tensor:  # (B, 4hw, n) full resolution -> (B, h, w, 4, n), 2a + b
            return t.unflatten(1, (h, 2, w, 2)).transpose(2, 3).reshape(b, h, w, 4, t.shape[-1])

        rstd = phases(torch.rsqrt_(var.add_(self.norm.eps)).unsqueeze(-1))
        mean_term = phases(torch.matmul(dm.transpose(1, 2), _tap_sums(wc, dm.dtype)))
        y = torch.add(num.view(b, h, w, 4, o).to(rstd.dtype), mean_term.to(rstd.dtype)).mul_(rstd)
        y = act_inplace(y.add_(bf.to(rstd.dtype)).to(num.dtype), self.act_name)
        return y.view(b, h, w, 2, 2, o).permute(0, 1, 3, 2, 4, 5).reshape(b, 2 * h, 2 * w, o)

    # -- fast statistics ------------------------------------------------------------------------------------
    def _fused_fast(self, x: torch.Tensor) -> torch.Tensor:
        """Fast fused soft split: patch statistics as box filters of ``sum_c x`` and ``sum_c x^2``
        (``var = E[x^2] - mu^2``, which cancels in float32 on flat patches with a large mean: ~6e-4 in disparity on
        real frames with saturated sky)."""
        k, s, p = self.kernel, self.stride, self.padding
        x = x.contiguous()  # token layout; its NCHW view is channels-last (the fast oneDNN path)
        wc, bf = self.folded()
        num = F.conv2d(x.permute(0, 3, 1, 2), wc.to(x.dtype), None, s, p)  # (B, O, H', W') channels-last
        xs = x.float()
        stats = torch.stack((xs.sum(-1), torch.linalg.vecdot(xs, xs)), dim=1)  # (B, 2, H, W): sum_c x, sum_c x^2
        pooled = _patch_mean(stats, k, s, p, self.d_in)  # patch E[x], E[x^2]
        mu = pooled[:, 0]
        var = torch.addcmul(pooled[:, 1], mu, mu, value=-1.0).clamp_min_(0.0)
        rstd = torch.rsqrt_(var.add_(self.norm.eps)).unsqueeze(-1)  # (B, H', W', 1)
        num = num.permute(0, 2, 3, 1)  # token layout (a view of the channels-last conv output)
        y = torch.addcmul(bf.to(num.dtype), num, rstd.to(num.dtype))
        return act_inplace(y, self.act_name)

    def _upcat_fast(self, y: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        """Fast :meth:`forward_upcat` (``E[x^2] - mu^2`` statistics)."""
        b, h, w, cy = y.shape
        o, d = self.d_out, self.d_in
        wc, bf = self.folded()
        wc = wc.view(o, d)
        a = F.linear(y, wc[:, :cy])  # (B, h, w, O)
        num = F.linear(skip, wc[:, cy:]).view(b, h, 2, w, 2, o)
        num.add_(a[:, :, None, :, None, :])
        ys, ss = y.float(), skip.float()
        s1 = ss.sum(-1).view(b, h, 2, w, 2).add_(ys.sum(-1)[:, :, None, :, None])
        s2 = torch.linalg.vecdot(ss, ss).view(b, h, 2, w, 2).add_(torch.linalg.vecdot(ys, ys)[:, :, None, :, None])
        mu = s1.div_(d)
        var = torch.addcmul(s2.div_(d), mu, mu, value=-1.0).clamp_min_(0.0)
        rstd = torch.rsqrt_(var.add_(self.norm.eps)).view(b, 2 * h, 2 * w, 1)
        out = torch.addcmul(bf.to(num.dtype), num.view(b, 2 * h, 2 * w, o), rstd.to(num.dtype))
        return act_inplace(out, self.act_name)

    def _up_fast(self, z: torch.Tensor) -> torch.Tensor:
        """Fast :meth:`forward_up` (``E[x^2] - mu^2`` statistics)."""
        b, h, w, _ = z.shape
        o = self.d_out
        wc, bf = self.folded()
        wp = _polyphase_3x3(wc)  # (4*O, C, 3, 3), output channel = (2a + b) * O + o
        z = z.contiguous()
        num = F.conv2d(z.permute(0, 3, 1, 2), wp.to(z.dtype), None, 1, 1).permute(0, 2, 3, 1)  # (B, h, w, 4*O)
        zs = z.float()
        stats = torch.stack((zs.sum(-1), torch.linalg.vecdot(zs, zs)), dim=1)  # (B, 2, h, w)
        ones = _polyphase_3x3(torch.ones(1, 1, 3, 3, dtype=stats.dtype, device=stats.device))  # (4, 1, 3, 3)
        pooled = F.conv2d(stats, ones.repeat(2, 1, 1, 1), None, 1, 1, groups=2) / (9 * self.d_in)  # (B, 8, h, w)
        mu, ex2 = pooled[:, :4], pooled[:, 4:]
        var = torch.addcmul(ex2, mu, mu, value=-1.0).clamp_min_(0.0)
        rstd = torch.rsqrt_(var.add_(self.norm.eps)).permute(0, 2, 3, 1).unsqueeze(-1)  # (B, h, w, 4, 1)
        y = torch.addcmul(bf.to(num.dtype), num.view(b, h, w, 4, o), rstd.to(num.dtype))
        y = act_inplace(y, self.act_name)
        return y.view(b, h, w, 2, 2, o).permute(0, 1, 3, 2, 4, 5).reshape(b, 2 * h, 2 * w, o)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.forward_fused(x) if self.fused else self.forward_reference(x)


def _sumsq(t: torch.Tensor, dim: int) -> torch.Tensor:
    """``sum(t^2, dim)``: ``linalg.vecdot`` (faster than ``var_mean`` here), unless autocast would run it in bf16
    (then square + sum, in ``t``'s dtype)."""
    if torch.is_autocast_enabled(t.device.type):
        return t.square().sum(dim)
    return torch.linalg.vecdot(t, t, dim=dim)


def _center(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-pixel centring: ``x (B, H, W, C)`` -> ``x - m`` (``x``'s dtype) and ``(B, 2, H, W)`` per-pixel channel
    mean ``m`` and (two-pass, population) variance ``v``, in float32 for bf16 / fp16 inputs and under autocast
    (float64 stays float64)."""
    xs = x.to(torch.promote_types(x.dtype, torch.float32))
    m = xs.mean(dim=-1, keepdim=True)
    xc = xs - m
    return xc.to(x.dtype), torch.stack((m.squeeze(-1), _sumsq(xc, -1).div_(x.shape[-1])), dim=1)  # NCHW: fast pool


def _patch_stats(mv: torch.Tensor, k: int, s: int, p: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Statistics of the k x k soft-split patches from per-pixel channel means / variances ``mv (B, 2, H, W)``:
    the variance of all the patch's values ``(B, L)`` and the pixel means minus the patch mean ``(B, k*k, L)``.

    Law of total variance (every pixel holds the same number of channels): ``var_P = mean_j v_j + var_j m_j``
    over the k*k pixels j of the patch, zero padding counting as pixels with ``m = v = 0`` as Unfold does. The
    between-pixel term is a two-pass variance over the unfolded *single-channel* mean map, so flat patches with a
    large mean do not cancel as ``E[x^2] - mu^2`` does in float32. Plain ops (average pooling without
    ``divisor_override``, which the ONNX translation drops; unfold): exported and compiled as they are.
    """
    pooled = F.avg_pool2d(mv, k, s, p, count_include_pad=True).flatten(2)  # (B, 2, L): mean_j m_j, mean_j v_j
    dm = F.unfold(mv[:, :1], k, padding=p, stride=s) - pooled[:, :1]  # (B, k*k, L)
    return torch.add(pooled[:, 1], _sumsq(dm, 1), alpha=1.0 / (k * k)), dm


def _tap_sums(wc: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    """``(O, C, k, k)`` folded kernels -> their channel sums per tap, ``(k*k, O)`` (unfold's tap order)."""
    return wc.sum(dim=1).flatten(1).t().to(dtype)


def _patch_mean(stats: torch.Tensor, k: int, s: int, p: int, d_in: int) -> torch.Tensor:
    """Means over the k x k soft-split patches of per-pixel channel sums (the fast path's statistics):
    ``(B, 2, H, W) -> (B, 2, H', W')``, window sums (zero padding counted, as Unfold) divided by ``D = k*k*d_in``.
    Eager only: the ONNX translation of ``avg_pool2d`` drops ``divisor_override``, and exports take the stable path.
    """
    return F.avg_pool2d(stats, k, s, p, divisor_override=k * k * d_in)


def _polyphase_3x3(w: torch.Tensor) -> torch.Tensor:
    """3x3 kernels ``(O, C, 3, 3)`` -> the four phase kernels of the same window on a x2 nearest-upsampled input,
    as 3x3 kernels on the low-resolution input ``(4*O, C, 3, 3)`` (phase p = 2a + b, channel p*O + o)."""
    rows = []
    for a in (0, 1):
        r = torch.zeros_like(w)
        if a == 0:
            r[:, :, 0] = w[:, :, 0]
            r[:, :, 1] = w[:, :, 1] + w[:, :, 2]
        else:
            r[:, :, 1] = w[:, :, 0] + w[:, :, 1]
            r[:, :, 2] = w[:, :, 2]
        for bb in (0, 1):
            c = torch.zeros_like(r)
            if bb == 0:
                c[..., 0] = r[..., 0]
                c[..., 1] = r[..., 1] + r[..., 2]
            else:
                c[..., 1] = r[..., 0] + r[..., 1]
                c[..., 2] = r[..., 2]
            rows.append(c)
    return torch.cat(rows, 0).contiguous(memory_format=torch.channels_last)


def upsample2_tokens(x: torch.Tensor) -> torch.Tensor:
    """Nearest-neighbour x2 upsampling in token layout: ``(B, H, W, C) -> (B, 2H, 2W, C)`` (one copy)."""
    b, h, w, c = x.shape
    return x[:, :, None, :, None, :].expand(b, h, 2, w, 2, c).reshape(b, 2 * h, 2 * w, c)
