"""sumo-bev's speed benchmarks, one home for all of them: ``python -m benchmarks --json`` (what ``make bench`` runs).

Sections (``--only NAME`` runs one; the JSON object has one key per section beside ``meta``):

results  raw libsumo vs the BEV environment per scenario x vehicle count, and the env step's parts
         (:mod:`benchmarks.sim`);
dataset  dataset builder frames/s with 1 and 2 worker processes (:mod:`benchmarks.sim`);
vae      CPU-profile VAE training img/s with the real loader vs tensors in memory; encoder latency
         (:mod:`benchmarks.learning`);
agent    closed-loop training of ``ours`` on intersection5 at 100 vehicles: decisions/s, simulated seconds
         per wall second against raw libsumo in the same run, and where the time goes (:mod:`benchmarks.learning`);
methods  the cost of each method of the comparison: decisions/s, gradient updates/s, time shares
         (:mod:`benchmarks.learning`).

Ratios are measured in one run (raw and env, local and learned, side by side), rates are medians over blocks.
The harness (section registry, timers, machine facts, CLI) is :mod:`benchmarks.core`; a new section is a function
decorated with ``@benchmarks.core.section("name")`` in a module that ``__main__`` imports.
"""
