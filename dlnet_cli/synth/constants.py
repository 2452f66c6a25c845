"""Constants shared by the synth stages: the public versions / limits and the scene extent along the road."""

from __future__ import annotations

GENERATOR_VERSION = "dlnet-synth 2"
EVAL_SEED_MIN = 1000  # seeds >= this are reserved for evaluation
ZFAR = 200.0  # meters: surfaces farther than this (camera z) are not drawn (depth 0, sky color)

NEAR = 0.05  # meters: ray hits closer than this (ray parameter = camera z) are ignored
BEHIND = 40.0  # meters: the scene starts this far behind the first camera
AHEAD = ZFAR + 60.0  # meters: and ends this far beyond the last camera
