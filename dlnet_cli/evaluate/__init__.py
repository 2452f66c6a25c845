"""Evaluation against ground truth (``dlnet eval``), pure scoring below the drivers.

- :mod:`.depth_metrics`: Monodepth2's depth errors, Eigen / Make3D crops, median scaling, mean over images.
- :mod:`.depth`: ``dlnet eval depth``: samples (image folder, video, KITTI split) and their scores, predicted
  through the inference path of ``dlnet depth``.
- :mod:`.worst`: the worst-frames figure (``--worst-png``).
- :mod:`.trajectory_metrics`: ATE, RPE, KITTI odometry errors, snippet ATE, Umeyama alignment, timestamp
  association (evo's semantics).
- :mod:`.trajectory`: ``dlnet eval trajectory``: matching, the summary, the plot.
"""
