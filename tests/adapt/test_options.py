"""Adaptation options: the checks of --adapt-minutes and the other knobs (one-line DlnetError)."""

from __future__ import annotations

import math

import pytest

from dlnet_cli.adapt.options import AdaptOptions, check_minutes
from dlnet_cli.errors import DlnetError


@pytest.mark.parametrize("minutes", [0, -1, -0.5, math.nan, math.inf])
def test_minutes_must_be_positive_and_finite(minutes):
    with pytest.raises(DlnetError, match="--adapt-minutes must be a positive number of minutes"):
        check_minutes(minutes)


def test_defaults_pass_and_round_trip():
    opts = AdaptOptions().check()
    assert check_minutes(0.25) == 0.25
    d = opts.to_dict()
    assert d["minutes"] == 5.0 and d["replay_seeds"] == [101, 202, 303, 404] and len(d["replay_speeds"]) == 4
    assert opts.replace(lr=1e-3).lr == 1e-3


@pytest.mark.parametrize(
    "change, message",
    [
        ({"replay_seeds": (101, 1001), "replay_speeds": (6.0, 9.0)}, "training seeds"),
        ({"replay_speeds": (6.0,)}, "one speed per replay seed"),
        ({"lr": 0.0}, "learning rate must be positive"),
        ({"outlier_mask": -1.0}, "outlier_mask must be >= 0"),
        ({"sparse_depth": -0.1}, "sparse_depth must be >= 0"),
        ({"video_per_batch": 0}, ">= 1 video snippet"),
    ],
)
def test_bad_options(change, message):
    with pytest.raises(DlnetError, match=message):
        AdaptOptions(**change).check()
