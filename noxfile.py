"""nox sessions: ``nox`` (tests), ``nox -s lint``; arguments after ``--`` go to the tool.

Sessions reuse their virtualenv between runs (torch is large); the CPU/CUDA
torch build is whatever ``pip install torch==2.14.1`` resolves to here.
"""

from __future__ import annotations

import nox

nox.options.sessions = ["tests"]
nox.options.reuse_existing_virtualenvs = True

TORCH = ("torch==2.14.1", "torchvision==0.29.1")


def _install(session: nox.Session, extras: str = "dev") -> None:
    session.install(*TORCH)
    session.install("-e", f".[{extras}]")


@nox.session
def tests(session: nox.Session) -> None:
    """The test suite (fast by default; ``-- -m slow`` for the slow ones, ``-- -k NAME`` to select)."""
    _install(session, "dev,sweeps,simtown")
    session.run("python", "-m", "pytest", *session.posargs)


@nox.session
def lint(session: nox.Session) -> None:
    """ruff check, ruff format --check, mypy (files from pyproject: src, sweeps), trove classifiers."""
    _install(session, "dev,sweeps")  # mypy reads optuna's types for sweeps/
    session.run("ruff", "check", ".")
    session.run("ruff", "format", "--check", ".")
    session.run("mypy")
    session.run("python", "-m", "pytest", "-q", "tests/cli/test_packaging.py", "-k", "classifiers")


@nox.session
def bench(session: nox.Session) -> None:
    """Efficiency benchmarks: results/bench.json and bench.md; ``-- --quick`` for a smoke run."""
    _install(session, "dev,simtown")  # SimTown scans by default
    session.run("lfp", "bench", *session.posargs)


@nox.session
def ablations(session: nox.Session) -> None:
    """Paper Table V: variants A-D x seeds -> results/ablations_<profile>.{csv,md,png} (docs/ablations.md)."""
    _install(session, "dev,sweeps,simtown")  # SimTown data
    session.run("python", "-m", "sweeps.ablations", *session.posargs)


@nox.session(name="closed_loop")
def closed_loop(session: nox.Session) -> None:
    """Variants A-D trained and driven in SimTown beside the SUMO and route experts (``-- --routes 4 --workers 2``)."""
    _install(session, "dev,sweeps,simtown")  # SimTown data
    session.run("python", "-m", "sweeps.closed_loop", *session.posargs)


@nox.session
def sweep(session: nox.Session) -> None:
    """Optuna study over the loss weights (``-- --trials N --workers W --storage URL --study NAME``)."""
    _install(session, "dev,sweeps,simtown")  # SimTown data
    session.run("python", "-m", "sweeps.loss_sweep", *session.posargs)
