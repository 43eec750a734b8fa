"""Optuna storages for the sweeps, and recovery from workers that died mid-trial.

``open_storage(url)``:

* a path, or ``journal:PATH`` — ``JournalStorage(JournalFileBackend(PATH))``,
  an append-only file with a file lock: safe for many worker processes on
  one machine (the default);
* any SQLAlchemy URL (``sqlite:///x.db``, ``postgresql://...``,
  ``mysql+pymysql://...``) — ``RDBStorage`` with Optuna's heartbeat
  (``heartbeat_interval`` s, ``grace_period`` s) and
  ``RetryHeartbeatStaleTrialCallback`` (``RetryFailedTrialCallback`` before
  Optuna 4.9): a trial whose worker stops beating (any
  machine) is marked FAIL and re-queued with the same parameters by the
  next worker that starts a trial.

The journal file has no heartbeat, so ``claim_trial`` records the worker's
host, PID and process start time on each trial (``user_attrs["worker"]``),
and ``fail_dead_trials`` — called by every worker before it starts — marks
FAIL each RUNNING trial whose worker process on this host no longer exists
(or whose owner was never recorded and which is older than
``unclaimed_after_s``), then re-queues its parameters (up to ``max_retry``
times; ``user_attrs["retry_of"]`` names the original trial).
"""

from __future__ import annotations

import datetime
import os
import socket
from pathlib import Path
from typing import Any

import optuna
from optuna.storages import BaseStorage, JournalStorage, RDBStorage, RetryFailedTrialCallback
from optuna.storages.journal import JournalFileBackend
from optuna.trial import TrialState

__all__ = ["claim_trial", "fail_dead_trials", "is_journal_url", "open_storage", "worker_identity"]

WORKER_ATTR = "worker"
RETRY_ATTR = "retry_of"


def is_journal_url(url: str) -> bool:
    """True for a journal-file location (a path or ``journal:PATH``), False for an SQLAlchemy URL."""
    return url.startswith("journal:") or "://" not in url


def open_storage(url: str, heartbeat_interval: int = 60, grace_period: int = 180, max_retry: int = 2) -> BaseStorage:
    """The storage behind ``url`` (see module docstring)."""
    if not url:
        raise ValueError("storage: expected a journal file path or an SQLAlchemy URL, got an empty string")
    if is_journal_url(url):
        path = Path(url.removeprefix("journal:")).expanduser()
        path.parent.mkdir(parents=True, exist_ok=True)
        return JournalStorage(JournalFileBackend(str(path)))
    try:
        return _rdb_storage(url, heartbeat_interval, grace_period, max_retry)
    except Exception as err:  # SQLAlchemy's: an unknown dialect, a malformed URL, a database it cannot open
        if not type(err).__module__.startswith("sqlalchemy"):
            raise
        first = (str(err).strip().splitlines() or [type(err).__name__])[0]
        raise ValueError(f"--storage {url!r}: cannot open it as an SQLAlchemy database ({first})") from err


def _rdb_storage(url: str, heartbeat_interval: int, grace_period: int, max_retry: int) -> BaseStorage:
    try:  # Optuna >= 4.9 names the stale-trial hook this way
        from optuna.storages import RetryHeartbeatStaleTrialCallback

        return RDBStorage(
            url,
            heartbeat_interval=heartbeat_interval,
            grace_period=grace_period,
            heartbeat_stale_trial_callback=RetryHeartbeatStaleTrialCallback(max_retry=max_retry),
        )
    except (ImportError, TypeError):
        return RDBStorage(
            url,
            heartbeat_interval=heartbeat_interval,
            grace_period=grace_period,
            failed_trial_callback=RetryFailedTrialCallback(max_retry=max_retry),
        )


def _process_start_ticks(pid: int) -> int | None:
    """Start time of process ``pid`` in clock ticks since boot (Linux ``/proc``), None where unknown."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    # the command name (field 2) may hold spaces; the fields after its closing parenthesis are fixed
    return int(stat.rsplit(")", 1)[1].split()[19])


def worker_identity() -> dict[str, Any]:
    """``{"host", "pid", "start_ticks"}`` of this process."""
    return {"host": socket.gethostname(), "pid": os.getpid(), "start_ticks": _process_start_ticks(os.getpid())}


def _alive(identity: dict[str, Any]) -> bool:
    pid = int(identity["pid"])
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    recorded = identity.get("start_ticks")
    return recorded is None or _process_start_ticks(pid) in (None, recorded)


def claim_trial(trial: optuna.trial.Trial) -> None:
    """Record this worker on ``trial`` so that ``fail_dead_trials`` can tell when it died."""
    trial.set_user_attr(WORKER_ATTR, worker_identity())


def fail_dead_trials(study: optuna.Study, max_retry: int = 2, unclaimed_after_s: float = 3600.0) -> list[int]:
    """Mark FAIL the RUNNING trials whose worker died on this host; re-queue them. Returns the failed numbers."""
    host = socket.gethostname()
    now = datetime.datetime.now()
    failed = []
    for trial in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        owner = trial.user_attrs.get(WORKER_ATTR)
        if owner is None:
            started = trial.datetime_start or now
            dead = (now - started).total_seconds() > unclaimed_after_s
        else:
            dead = owner.get("host") == host and not _alive(owner)
        if not dead:
            continue
        try:
            study.tell(trial.number, state=TrialState.FAIL)
        except (ValueError, RuntimeError):  # finished meanwhile by another worker
            continue
        failed.append(trial.number)
        history = [*trial.user_attrs.get("retry_history", []), trial.number]
        if len(history) <= max_retry:
            study.enqueue_trial(
                dict(trial.params),
                user_attrs={RETRY_ATTR: history[0], "retry_history": history},
            )
    return failed
