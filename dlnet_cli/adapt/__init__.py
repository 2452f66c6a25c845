"""Self-supervised adaptation of the depth and pose networks to the user's own video (``dlnet adapt``,
``dlnet depth --adapt``, ``dlnet reconstruct --adapt``), safe by construction.

Its own layer between ``reconstruct`` and ``train``: it drives the existing :class:`~dlnet_cli.train.trainer.Trainer`
and its losses, and never imports the commands above it. Modules, in the order a run uses them:

* :mod:`~dlnet_cli.adapt.options`: :class:`~dlnet_cli.adapt.options.AdaptOptions` (time budget, batch mix, masks,
  replay, guard) and their checks;
* :mod:`~dlnet_cli.adapt.video`: the video at the network resolution in memory, its snippets, the motion test
  (GPS speed or photometric) that skips snippets without ego-motion, the held-out snippets of the guard;
* :mod:`~dlnet_cli.adapt.replay`: short synthetic drives with ground-truth depth (seeds < 900), rendered once and
  cached in the user cache folder, mixed into every batch;
* :mod:`~dlnet_cli.adapt.masks`, :mod:`~dlnet_cli.train.tracks`, :mod:`~dlnet_cli.adapt.track_poses`: the frozen
  auto-mask, the sparse depth triangulated from the video's KLT feature tracks on its static parts (OpenCV), and
  the two-view relative poses of those tracks, per training snippet;
* :mod:`~dlnet_cli.adapt.metric`, :mod:`~dlnet_cli.adapt.pose_head`: closed-form starts: the GPS metric scale, and
  the pose network's last layer fitted to the two-view poses (and GPS steps) where the video shows it wrong;
* :mod:`~dlnet_cli.adapt.extra`: the extra losses passed to ``Trainer.extra_loss``: the GPS velocity loss
  (PackNet-SfM), the sparse-depth loss, the two-view pose loss and the L2-SP pull towards the starting weights;
* :mod:`~dlnet_cli.adapt.guard`: the held-out photometric error before / after, and the keep-or-revert decision;
* :mod:`~dlnet_cli.adapt.pose_refit`, :mod:`~dlnet_cli.adapt.step_lengths`: once the guard kept the adapted
  networks, that layer fitted again on every snippet the trajectory uses (step lengths: GPS, or the network's fused
  with the baseline ratios the tracks prove), kept only if their photometric error does not rise;
* :mod:`~dlnet_cli.adapt.loop`: the wall-clock loop (mixed batches, progress bar, log);
* :mod:`~dlnet_cli.adapt.run`: the whole run (:func:`~dlnet_cli.adapt.run.run_adaptation`) and its run folder.
"""
