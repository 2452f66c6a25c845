"""Image masks: which pixels of a frame follow the camera's motion.

One home for the masks that keep pixels out of fusion, pose refinement, the road-plane fit and the training losses:
:mod:`~dlnet_cli.masks.sky` (the sky, from colour, smoothness, the top border and the horizon) and
:mod:`~dlnet_cli.masks.static` (the static region of a dashcam video: hood, dashboard, burnt-in text, letterbox
bars, from the video's temporal statistics).
"""
