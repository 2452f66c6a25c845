"""The paper's augmentation (after Monodepth2): a horizontal flip and a colour jitter, one draw per snippet.

A horizontal flip (probability 0.5) applies to the whole snippet, its K (``cx' = W - 1 - cx``, see
:func:`flip_intrinsics`) and its GT depth; a colour jitter (probability 0.5: brightness, contrast, saturation factors
in [0.8, 1.2], hue shift in [-0.1, 0.1] of a turn, :class:`ColorJitterParams`) applies with the *same* parameters to
the three frames, in that fixed order, to the network inputs only; the loss compares the un-jittered frames (see
:class:`dlnet_cli.train.dataset.SnippetDataset`). Random cropping/scaling, which the paper lists, is not applied:
Monodepth2's code, which the paper follows, only flips and jitters. kornia's ``ColorJiggle`` samples parameters per
batch element, so the parameters are drawn here per snippet and applied with plain tensor ops
(``kornia.enhance.adjust_hue`` for hue).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from torch import Tensor


# --------------------------------------------------------------------------------------------- augmentation
def _gray(x: Tensor) -> Tensor:
    return (0.299 * x[:, 0:1] + 0.587 * x[:, 1:2] + 0.114 * x[:, 2:3]).clamp(0, 1)


@dataclass(frozen=True)
class ColorJitterParams:
    """Factors of one snippet's colour jitter (torchvision semantics; hue in fractions of a turn)."""

    brightness: float
    contrast: float
    saturation: float
    hue: float

    @classmethod
    def sample(cls, rng: np.random.Generator, b=0.2, c=0.2, s=0.2, h=0.1) -> ColorJitterParams:
        """Factors drawn uniformly from [1 - b, 1 + b], [1 - c, 1 + c], [1 - s, 1 + s] and [-h, h]."""
        return cls(
            float(rng.uniform(1 - b, 1 + b)),
            float(rng.uniform(1 - c, 1 + c)),
            float(rng.uniform(1 - s, 1 + s)),
            float(rng.uniform(-h, h)),
        )


def color_jitter(x: Tensor, p: ColorJitterParams) -> Tensor:
    """Apply one set of jitter parameters to every image of x (N,3,H,W) in [0,1]: brightness, contrast, saturation,
    hue, in that order (torchvision's formulas; hue via ``kornia.enhance.adjust_hue``)."""
    import kornia.enhance

    x = (x * p.brightness).clamp(0, 1)
    mean = _gray(x).mean(dim=(1, 2, 3), keepdim=True)
    x = ((x - mean) * p.contrast + mean).clamp(0, 1)
    g = _gray(x)
    x = ((x - g) * p.saturation + g).clamp(0, 1)
    if p.hue != 0:
        x = kornia.enhance.adjust_hue(x, p.hue * 2 * math.pi).clamp(0, 1)
    return x


def flip_intrinsics(K: np.ndarray, width: int) -> np.ndarray:
    """K (3,3) of the horizontally flipped image: ``cx' = W - 1 - cx``.

    Exact in the project's pixel convention (:mod:`dlnet_cli.geometry.camera`,
    :func:`dlnet_cli.geometry.projection.pixel_grid`, the synth renderer: pixel centres at integer coordinates),
    where flipping maps pixel u to W-1-u. (In a pixel-edge convention it would read W - cx.)
    """
    K = K.copy()
    K[0, 2] = (width - 1) - K[0, 2]
    return K
