"""The multi-head VAE (paper §IV-B, §V-B): settings, model, training, checkpoints, benchmark, command line.

* :mod:`training.vae.config`: :class:`~training.vae.config.VAEConfig`, loss presets, profiles, ``make_config``.
* :mod:`training.vae.model`: the ResNet-18 encoder, the decoder heads, the loss.
* :mod:`training.vae.train`: the training loop (``train``), validation curves and sample figures.
* :mod:`training.vae.checkpoint`: the checkpoint format; ``load_vae``, ``load_encoder``, ``encode``,
  ``write_untrained_checkpoint``.
* ``python -m training.vae``: the command line (training/vae/__main__.py).
"""
