"""Inference: from input frames to depth and camera motion, the one path of every command.

- :mod:`.preprocess`: :class:`~.preprocess.Preprocessor` (undistort, crop to the model's aspect, resize; ``uncrop``
  back to the input resolution).
- :mod:`.predictor`: :func:`~.predictor.predict_depth`, the network providers :class:`~.predictor.NetworkDepth` /
  :class:`~.predictor.NetworkPose`, and :class:`~.predictor.FramePredictor` (whole frames of any size -> depth at
  that size, as ``dlnet depth`` writes it).
- :mod:`.providers`: ground-truth providers (synthetic depth and poses) for tests and oracle runs.
"""
