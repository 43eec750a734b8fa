"""Scoring under leaderboard-1.0 rules, from step observations only (no simulator here): ``score_types`` (what
the scorer reads and writes), ``criteria`` (each criterion with its own route index), ``scoring``
(``RouteScorer``), ``results`` (the leaderboard-shaped results file and its global record), ``table`` (the
comparison table)."""
