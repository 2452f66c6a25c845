"""Self-supervised training of the depth and pose networks (``dlnet train``), one module per concern.

Data, in the order it flows:

* :mod:`~dlnet_cli.train.sources`: training sequences (videos, image folders, synth drives, 7-Scenes) read at random
  at the training resolution, preprocessed exactly as at inference;
* :mod:`~dlnet_cli.train.dataset`: 3-frame snippets of those sequences (and of KITTI raw splits), with K and GT depth;
* :mod:`~dlnet_cli.train.augment`: the flip and colour jitter of a snippet;
* :mod:`~dlnet_cli.train.distributed`: ``torchrun`` processes, the device, the epoch sampler (data order);
* :mod:`~dlnet_cli.train.loader`: the DataLoader and its worker processes.

Training:

* :mod:`~dlnet_cli.train.losses`: the paper's losses;
* :mod:`~dlnet_cli.train.trainer`: networks, optimizer, schedule, one step, validation, checkpoint save / load;
* :mod:`~dlnet_cli.train.loop`: :meth:`Trainer.fit <dlnet_cli.train.trainer.Trainer.fit>`'s control (logging,
  validation, checkpoints, stopping);
* :mod:`~dlnet_cli.train.checkpoints`: the checkpoint format (no pickles) and exact-resume checks;
* :mod:`~dlnet_cli.train.signals`: Ctrl-C / ``kill`` stop after the current step;
* :mod:`~dlnet_cli.train.curves`, :mod:`~dlnet_cli.train.progress`: ``log.jsonl`` / ``loss.png``, the progress bar;
* :mod:`~dlnet_cli.train.run`: the whole ``dlnet train`` command (checks, data, resume, the run folder).
"""
