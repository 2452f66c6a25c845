"""What a synthetic world is made of (:class:`WorldSpec`) and what one rendered frame holds (:class:`SynthFrame`).

``WorldSpec()`` (``scene="street"``, everything else off) is the v1 street of ``dlnet-synth 1``, bit for bit: every
v2 feature draws from its own random generator (``np.random.default_rng([seed, <purpose tag>])``), never from the
v1 stream, so switching a feature on or off leaves the other draws unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from dlnet_cli.synth.dashcam import DashcamSpec

SceneType = Literal["street", "city", "residential", "highway", "rural", "mixed"]
SCENE_TYPES: tuple[str, ...] = ("street", "city", "residential", "highway", "rural", "mixed")


@dataclass(frozen=True)
class WorldSpec:
    """The content, camera and sensor of a synthetic drive.

    Attributes:
        scene: scene type; ``"street"`` is the v1 street (no traffic, fixed camera, clean sensor), ``"mixed"``
            picks one of city / residential / highway / rural per seed.
        traffic: vehicles (car, van, truck with trailer, bus) ahead, adjacent, oncoming and parked, some moving.
        textures: folder of real photographs / a video whose crops texture surfaces (``None``: procedural).
        camera: randomise the camera per seed (horizontal FOV 40-110 deg, height 1.2-2.5 m, pitch / roll noise,
            principal point offset); ``False`` keeps the v1 camera (fx = 0.58 W, centered, the given height).
        distortion: radial-tangential lens distortion, written to ``K.txt``'s ``dist`` line and applied to
            ``frames/`` and ``video.mp4`` (the ground truth stays undistorted).
        sensor: sensor effects on ``frames/`` and ``video.mp4`` (motion blur, noise, exposure, JPEG artefacts).
        light: randomise light and sky (sun direction with cast shadows, overcast, dusk, haze, several skies).
        dashcam: dashcam artefacts on the recorded image (hood, overlay, reflection, letterbox;
            :mod:`dlnet_cli.synth.dashcam`), all off by default.
    """

    scene: SceneType = "street"
    traffic: bool = False
    textures: Path | None = None
    camera: bool = False
    distortion: bool = False
    sensor: bool = False
    light: bool = False
    dashcam: DashcamSpec = DashcamSpec()

    @classmethod
    def v2(cls, scene: SceneType = "mixed", textures: Path | None = None) -> WorldSpec:
        """Everything on (the ``dlnet synth`` default for every scene but ``street``)."""
        if scene == "street":
            return cls()
        return cls(scene, True, textures, True, True, True, True)


@dataclass
class SynthFrame:
    """One rendered frame, ``H x W`` pixels.

    Attributes:
        rgb: ``(H, W, 3)`` uint8, what the camera records (lens distortion and sensor effects applied, when on):
            ``frames/`` and ``video.mp4``.
        clean: ``(H, W, 3)`` uint8 undistorted, noise-free render (the warp self-check runs on it).
        depth: ``(H, W)`` float32 camera z in meters for the undistorted image; 0 = no depth (sky, beyond zfar).
        sky: ``(H, W)`` bool, sky pixels of the undistorted image.
        moving: ``(H, W)`` bool, pixels of objects that move in the world (vehicles with their own velocity).
        ids: ``(H, W)`` int32 object id per pixel (0 = road / ground / sky / static scenery without an id).
        static: ``(H, W)`` bool pixels of the recorded image that do not move with the scene (dashcam hood, overlay
            box, letterbox bars; in the recorded image's pixels), None without such artefacts.
    """

    rgb: np.ndarray
    clean: np.ndarray
    depth: np.ndarray
    sky: np.ndarray
    moving: np.ndarray
    ids: np.ndarray
    static: np.ndarray | None = None
