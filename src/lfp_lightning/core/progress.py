"""Progress that suits its output: a live tqdm bar on a terminal, plain lines at most every few seconds elsewhere.

tqdm redraws its bar with carriage returns many times a second; written to a log file (``lfp quickstart >
log``, ``nohup``) that is thousands of ``\\r`` updates. ``progress_bar`` gives tqdm when stderr is a terminal
and a ``LineProgress`` otherwise: one line ``desc: n/total unit (rate, elapsed) postfix`` when at least
``interval_s`` passed since the last, and one at the end.
"""

from __future__ import annotations

import sys
import time
from typing import IO, Any

__all__ = ["LINE_INTERVAL_S", "LineProgress", "is_terminal", "progress_bar"]

LINE_INTERVAL_S = 15.0


def is_terminal(stream: IO[str] | None = None) -> bool:
    """Whether ``stream`` (default ``sys.stderr``) is a terminal."""
    stream = sys.stderr if stream is None else stream
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # closed or a stream without isatty
        return False


class LineProgress:
    """The part of tqdm's interface the commands use (``update``, ``set_postfix_str``, ``write``, ``close``,
    ``n``), printing plain lines to ``file`` (default stderr) at most every ``interval_s`` seconds."""

    def __init__(
        self,
        total: int | None = None,
        desc: str = "",
        unit: str = "it",
        initial: int = 0,
        disable: bool = False,
        interval_s: float = LINE_INTERVAL_S,
        file: IO[str] | None = None,
    ) -> None:
        self.total, self.desc, self.unit, self.n = total, desc, unit, initial
        self.disable, self.interval_s, self.file = disable, interval_s, file
        self.postfix = ""
        self.started = self.last = time.monotonic()
        self.initial = initial
        self.closed = False

    def _line(self) -> str:
        elapsed = time.monotonic() - self.started
        rate = (self.n - self.initial) / elapsed if elapsed > 0 else 0.0
        total = f"/{self.total}" if self.total is not None else ""
        postfix = f" {self.postfix}" if self.postfix else ""
        return f"{self.desc}: {self.n}{total} {self.unit} ({rate:.1f} {self.unit}/s, {elapsed:.0f} s){postfix}"

    def _print(self) -> None:
        if not self.disable:
            print(self._line(), file=self.file or sys.stderr, flush=True)
        self.last = time.monotonic()

    def update(self, n: int = 1) -> None:
        self.n += n
        if time.monotonic() - self.last >= self.interval_s:
            self._print()

    def set_postfix_str(self, text: str = "", refresh: bool = True) -> None:
        self.postfix = text

    def write(self, text: str) -> None:
        if not self.disable:
            print(text, file=self.file or sys.stderr, flush=True)

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self._print()


def progress_bar(total: int | None = None, desc: str = "", unit: str = "it", initial: int = 0,
                 disable: bool = False) -> Any:  # fmt: skip
    """A tqdm bar on a terminal, else a ``LineProgress``; same arguments."""
    if is_terminal():
        from tqdm import tqdm

        return tqdm(total=total, desc=desc, unit=unit, initial=initial, disable=disable)
    return LineProgress(total=total, desc=desc, unit=unit, initial=initial, disable=disable)
