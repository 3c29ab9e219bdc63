"""The paper's experiments end to end: dataset -> VAEs -> agents -> tables, curves, figures, report.

    python -m evaluation.pipeline --profile demo       # make demo: small, minutes on a laptop CPU
    python -m evaluation.pipeline --profile cpu        # make reproduce: the paper's experiments, reduced for a CPU
    python -m evaluation.pipeline --profile paper      # make reproduce PROFILE=paper: paper scale, for a GPU
    python -m evaluation.pipeline --profile cpu --plan # what is done, what is left, and the order

The work is a graph of units (one dataset, one VAE per head set and dataset share, one agent
per scenario x method x seed, one evaluation per scenario x method, ...), run by up to
``--jobs`` processes at once, each unit when the units it needs are done; with ``--executor ray``
(``--ray-address`` for a cluster) every ready unit is a Ray task with its resources instead
(docs/cluster.md). A unit is done when
its final files exist, so the pipeline resumes at the unit where it stopped, also from a fresh
clone that holds the finished files of an earlier run (the dataset, checkpoints and TensorBoard
logs are never needed for that): an interrupted VAE or agent continues from its checkpoint, an
interrupted evaluation from its ``results.csv``. Each unit logs to ``<root>/logs/<unit>.log``;
``<root>/units.csv`` holds every unit's wall time; ``<root>/README.md`` is the report (tables
next to the paper's numbers, figures, timings), rewritten at the end of every run.

Outputs under ``--root`` (default ``runs/<profile>``): ``data/``, ``vae/<heads>[_<share>]/``,
``rl/<scenario>/<method>/seed<k>/``, ``eval/<scenario>/`` (Tables I-III), ``eval/generalise/``
(Table IV), ``eval/recordings_<scenario>/``, ``figures/`` (learning curves, Fig. 9).

The parts: :mod:`.profiles` (the sizes of a run, ``profiles/<name>.yaml``), :mod:`.plan` (the unit
graph, which units are done, ``units.csv``), :mod:`.runner` (runs the units, then the figures and
the report), ``__main__`` (the command line).
"""
from __future__ import annotations

from .plan import UNIT_COLUMNS, Unit, finished_units, is_done, plan, read_units
from .profiles import Profile, load_profile, profile_names

__all__ = ["UNIT_COLUMNS", "Profile", "Unit", "finished_units", "is_done", "load_profile", "plan", "profile_names",
           "read_units"]
