"""Efficiency benchmarks of LFP (paper Tables III and IV).

``lfp bench`` runs them all and writes ``results/bench.json`` and
``results/bench.md``. Each benchmark is one module with a ``run_*``
function returning a JSON-ready dict:

* ``latency``: batch-1 inference latency/FPS of variants A-D, interleaved,
  the D/C ratio, and a per-module breakdown;
* ``features``: LiDAR feature counts on SimTown scans (voxels, pillars,
  lane-level pillars), as Table IV;
* ``pillar_throughput``: pillarisation + lane-level sampling against a
  dynamic-pillar reference (``torch.unique`` + scatter), and how the LFE's
  cost scales with scan size and kept pillars;
* ``memory``: peak RSS (CPU) / peak allocated memory (GPU), inference and
  training;
* ``flops``: FLOPs per module and achieved GFLOP/s against a dense matmul.

``machine`` describes the machine and ``report`` writes the results.
"""
