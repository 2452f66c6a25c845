"""Footprint-filtered textures: coverage of stripes, mip-mapped noise range and determinism."""

from __future__ import annotations

import numpy as np

from dlnet_cli.synth.textures import Noise, band, pulses


def test_pulses_and_band_coverage() -> None:
    x = np.array([0.05, 0.5, 3.0])
    # narrow footprint: inside / outside the pulse [0, 0.1] of period 1; wide footprint: the duty cycle
    assert np.allclose(pulses(x[:2], 1.0, 0.1, np.full(2, 1e-3)), [1.0, 0.0])
    assert np.allclose(pulses(x[2:], 1.0, 0.1, np.array([10.0])), 0.1)
    assert np.allclose(band(np.array([0.0, 2.0]), -1.0, 1.0, np.array([1e-3, 2.0])), [1.0, 0.0])
    assert np.allclose(band(np.array([1.0]), -1.0, 1.0, np.array([2.0])), 0.5)


def test_noise_sample_range_and_determinism() -> None:
    a, b = Noise(np.random.default_rng(0), size=32), Noise(np.random.default_rng(0), size=32)
    u = np.linspace(0.0, 5.0, 200)
    for fp in (0.001, 0.3, 100.0):  # fine to coarsest mip level
        s = a.sample(u, u[::-1].copy(), np.full(u.size, fp), 0.02)
        assert s.shape == (200, 3) and s.dtype == np.float32 and s.min() >= 0.0 and s.max() <= 1.0
        assert np.array_equal(s, b.sample(u, u[::-1].copy(), np.full(u.size, fp), 0.02))
    fine, coarse = (a.sample(u, u, np.full(u.size, fp), 0.02) for fp in (0.001, 1e3))
    assert (coarse.std(0) < 0.5 * fine.std(0)).all()  # wide footprints read the smooth top of the pyramid
