"""Procedural driving scenes rendered with exact ground truth (depth, poses, intrinsics, sky / moving / id masks).

A drive is a camera moving forward at ``speed`` m/s, ``height`` m above a flat road that curves gently (random
curvature per seed), with small smooth pitch / yaw / roll noise. The scene is made of analytic primitives that every
pixel's ray is intersected with exactly (vectorised ray casting in numpy). What the world holds is a
:class:`~.spec.WorldSpec`:

* ``WorldSpec()`` (``scene="street"``, the v1 world of ``dlnet-synth 1``, bit for bit): the road plane
  ``y = height`` (world = first camera frame: x right, y down, z forward) with asphalt and lane markings, raised
  sidewalks with paving and curbs, building blocks, street lights, trees, parked cars; a gradient sky at infinity
  (depth 0 in the ground truth); a fixed camera (fx = 0.58 W, centered) and sun; the recorded image is the render.
* ``WorldSpec.v2(scene)`` (``city``, ``residential``, ``highway``, ``rural``, ``mixed``: one of them per seed),
  everything on: scenery of the scene type (optionally textured from photographs), traffic (cars, vans, trucks,
  buses; parked, ahead, oncoming, some moving); a random camera (horizontal FOV 40-110 deg, height 1.2-2.5 m, pitch /
  roll offsets and wobble, principal point offset: :mod:`.camera`) with radial-tangential lens distortion; random
  light (sun direction with cast shadows on the ground, overcast, dusk, haze, cloudy skies: :mod:`.light`); sensor
  effects (motion blur, noise, exposure / white balance / gamma drift, JPEG: :mod:`.sensor`).

Ground truth is exact and always for the undistorted, noise-free render (:attr:`SynthDrive.K`): depth is camera z
in meters, surfaces farther than ``ZFAR`` m are not drawn. With lens distortion the recorded image (``frames/``,
``video.mp4``) is that render resampled through the lens of ``K.txt``, and the tool's own undistortion of it (the
``dist`` line of ``K.txt``) gives back the ground truth's image and K. Every color is a function of the world
position and the surface only (world-anchored textures, light, shadows; filtered by the pixel footprint): warping
frame t+1 onto frame t with the ground-truth depth, relative pose and K reproduces the clean frame t up to
resampling (and, in v2, moving objects and a mild haze). Every v2 feature draws from its own random generator, so
switching one on or off leaves the others' draws unchanged.

Same seed, same drive; different seeds give different layouts, curvature, palettes and textures. Seeds
``>= EVAL_SEED_MIN`` (1000) are reserved for evaluation: never train on them.

Modules, in the order of the data flow: :mod:`.spec` (:class:`WorldSpec`, :class:`SynthFrame`), :mod:`.camera`
(intrinsics, mounting, lens), :mod:`.path` (road center line, camera poses), :mod:`.scenery` (scene types),
:mod:`.layout` (road cross-section), :mod:`.scene` / :mod:`.roadside` (static objects), :mod:`.traffic` /
:mod:`.vehicles` (vehicles), :mod:`.textures` / :mod:`.photos` (filtered noise and stripes, photo detail),
:mod:`.raycast` (ray / primitive and ground intersections), :mod:`.shading` / :mod:`.materials` (materials),
:mod:`.light` (sun, sky, haze, shadows), :mod:`.sensor` (the recorded image), :mod:`.drive` (:class:`SynthDrive`),
:mod:`.writer` (:func:`render_drive`); :mod:`.constants`.

>>> drive = SynthDrive(seed=1, frames=3, size=(64, 32))
>>> rgb, depth = drive.render(1)
>>> rgb.shape, rgb.dtype.name, depth.shape, depth.dtype.name, drive.K.shape, drive.pose(0).tolist()[0]
((32, 64, 3), 'uint8', (32, 64), 'float32', (3, 3), [1.0, 0.0, 0.0, 0.0])
"""

from __future__ import annotations

from dlnet_cli.synth.constants import EVAL_SEED_MIN, GENERATOR_VERSION, ZFAR
from dlnet_cli.synth.drive import SynthDrive
from dlnet_cli.synth.writer import render_drive

__all__ = ["GENERATOR_VERSION", "EVAL_SEED_MIN", "ZFAR", "SynthDrive", "render_drive"]
