"""Every case of the bad-input matrix (``bad_input_cases.py``) is answered as docs/reliability.md promises: a
refusal is exit 2 with one message line that names the option, file or value at fault, and no traceback, no
silent acceptance, no hang, nothing written into the working folder; a documented case is handled as its note says.

Each case runs in its own forked process (``case_server.py``). The cases of the commands that build a trainer or
drive a route (``SLOW_COMMANDS``) are marked slow; the rest run by default.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from bad_input_cases import SCRATCH, Case, all_cases, build_fixtures, classify, message_lines

from paths import ROOT

TIMEOUT_S = 90.0  # per case: beyond it the case is a hang
STRAYS = ("results", "data", "dataset.json", "lightning_logs", "checkpoints", "wandb")


class CaseRunner:
    """The fixtures and a running ``case_server.py``."""

    def __init__(self, root: Path) -> None:
        self.fixtures = build_fixtures(root / "fx")
        self.fixtures["root"] = str(root / "fx")
        self.cwd = root / "cwd"
        self.cwd.mkdir()
        self.stderr = root / "stderr.txt"
        path = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p)  # keep the caller's
        env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "WANDB_MODE": "disabled",
               "PYTHONWARNINGS": "ignore", "PYTHONPATH": path}  # fmt: skip
        env.pop("LFP_DEBUG", None)
        self.server = subprocess.Popen(
            [sys.executable, str(Path(__file__).with_name("case_server.py"))],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env, cwd=self.cwd,
        )  # fmt: skip
        assert self.server.stdout is not None and json.loads(self.server.stdout.readline()) == {"ready": True}

    def argv(self, case: Case) -> list[str]:
        return [a.format(**self.fixtures) for a in case.argv]

    def run(self, case: Case) -> tuple[int | None, str]:
        """(exit status or None at the timeout, stderr) of ``case``, after removing what earlier cases wrote."""
        for scratch in SCRATCH:
            path = Path(self.fixtures["root"]) / scratch
            if path.is_dir():
                shutil.rmtree(path)
            elif path.exists():
                path.unlink()
        request = {"argv": self.argv(case), "module": case.module, "cwd": str(self.cwd), "stderr": str(self.stderr),
                   "timeout": TIMEOUT_S}  # fmt: skip
        assert self.server.stdin is not None and self.server.stdout is not None
        self.server.stdin.write(json.dumps(request) + "\n")
        self.server.stdin.flush()
        answer = json.loads(self.server.stdout.readline())
        return answer["rc"], self.stderr.read_text(errors="replace")

    def close(self) -> None:
        assert self.server.stdin is not None
        self.server.stdin.close()
        try:
            self.server.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.server.kill()
            self.server.wait()


@pytest.fixture(scope="module")
def runner(tmp_path_factory: pytest.TempPathFactory) -> Iterator[CaseRunner]:
    runner = CaseRunner(tmp_path_factory.mktemp("bad_inputs"))
    yield runner
    runner.close()


def _words(argv: list[str]) -> set[str]:
    """What a message may name to say where the fault is: each option (``--rig``, ``data_dir`` from
    ``--data.init_args.data_dir=x``), each value and, for a path, its last part."""
    words: set[str] = set()
    for arg in argv:
        option, _, value = arg.partition("=") if arg.startswith("--") else ("", "", arg)
        if option:
            words.add(option)
            words.add(option.removeprefix("--").split(".")[-1])
        if value:
            words.add(value)
            words.add(Path(value).name)
    return {w for w in words if len(w) > 1}


def names_the_fault(line: str, argv: list[str]) -> bool:
    """Whether the refusal ``line`` names an option, a value or a file of ``argv``."""
    return any(word in line for word in _words(argv))


@pytest.mark.parametrize(
    "case", [pytest.param(c, id=c.id, marks=[pytest.mark.slow] if c.slow else []) for c in all_cases()]
)
def test_bad_input_is_answered_as_documented(case: Case, runner: CaseRunner) -> None:
    rc, stderr = runner.run(case)
    klass, detail = classify(case, rc, stderr)
    strays = [name for name in STRAYS if (runner.cwd / name).exists()]
    for name in strays:
        shutil.rmtree(runner.cwd / name, ignore_errors=True)
        (runner.cwd / name).unlink(missing_ok=True)
    expected = "documented" if case.expect == "accept" else "clear"
    assert klass == expected, f"{case.id} ({case.note}): {klass}: {detail}\n--- stderr tail:\n{stderr[-3000:]}"
    if klass == "clear":
        line = message_lines(stderr)[-1]
        assert names_the_fault(line, runner.argv(case)), f"{case.id}: the refusal names no option or file: {line}"
    assert not strays, f"{case.id}: left {strays} in the working folder"


def test_the_matrix_covers_every_command_and_category() -> None:
    """The matrix is not quietly thinned out: every ``lfp`` command and sweep CLI, every category, ~250 cases."""
    cases = all_cases()
    commands = {c.command for c in cases}
    assert {"fit", "validate", "test", "predict", "generate", "show", "quickstart", "bench", "evaluate", "baseline",
            "export", "loss_sweep", "ablations", "closed_loop", "lfp"} <= commands  # fmt: skip
    assert {c.category for c in cases} == {"paths", "numbers", "names", "sizes", "corrupt", "empty splits"}
    assert len(cases) >= 245 and len({c.id for c in cases}) == len(cases)
