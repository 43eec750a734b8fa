"""Experiment drivers of lfp-lightning (run by nox, not shipped in the wheel).

* ``python -m sweeps.ablations`` — paper Table V: variants A–D × seeds,
  offline DS/RC/IS proxies, lane-point L1 and attribute F1.
* ``python -m sweeps.loss_sweep`` — Optuna studies over the eight loss
  weights (TPE + median pruning), over the variant (brute force), or DS proxy
  vs latency (multi-objective, Pareto front).
* ``sweeps.plots`` — Optuna's matplotlib plots as PNG.

Shared parts: ``profiles`` (sizes per use), ``training`` (one train + eval
run), ``loggers`` (CSV always, wandb offline by default), ``storage``
(journal file or RDB, dead-worker recovery), ``data`` (SimTown generation).
"""
