"""Every command line the README documents still parses: ``lfp fit|test ...`` lines through LightningCLI's own
parser (``--print_config``, which parses and stops), the other ``lfp`` subcommands and the ``nox`` sweep sessions
(their ``sweeps`` module's parser) through their help, which must list every flag a line uses."""

from __future__ import annotations

import importlib
import re
import shlex
import sys
from pathlib import Path

import pytest

from paths import ROOT

README = ROOT / "README.md"
NOX_MODULES = {"ablations": "sweeps.ablations", "sweep": "sweeps.loss_sweep", "closed_loop": "sweeps.closed_loop"}
LIGHTNING = ("fit", "validate", "test", "predict")


def _code_lines(path: Path) -> list[str]:
    """The shell lines inside the ``` blocks of ``path`` (comments stripped)."""
    lines, inside = [], False
    for line in path.read_text().splitlines():
        if line.strip().startswith("```"):
            inside = not inside
            continue
        if inside:
            text = line.split("  #", 1)[0].strip()
            if text.startswith(("lfp ", "nox -s ")):
                lines.append(text)
    return lines


def _flags(words: list[str]) -> list[str]:
    return sorted({word.split("=", 1)[0] for word in words if word.startswith("--") and word != "--"})


LINES = _code_lines(README)


def test_the_readme_documents_commands() -> None:
    assert any(line.startswith("lfp fit ") for line in LINES) and any(line.startswith("nox -s ") for line in LINES)
    noxfile = (ROOT / "noxfile.py").read_text()
    for session, module in NOX_MODULES.items():  # the mapping below follows the noxfile
        assert f'"-m", "{module}"' in noxfile, session


@pytest.mark.parametrize("line", LINES)
def test_a_documented_command_line_parses(
    line: str, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    from lfp_lightning.cli import main

    monkeypatch.setattr(sys, "argv", ["lfp"])
    words = shlex.split(line)
    if words[0] == "nox":
        session = words[2]
        if session not in NOX_MODULES:
            pytest.skip(f"nox -s {session} takes no arguments of its own")
        rest = words[words.index("--") + 1 :] if "--" in words else []
        help_text = importlib.import_module(NOX_MODULES[session]).build_parser().format_help()
    elif words[1] in LIGHTNING:  # LightningCLI parses the whole line, prints the config and stops
        monkeypatch.chdir(ROOT)  # the lines name configs/ relative to the checkout
        assert main([*words[1:], "--print_config"]) == 0, f"{line}: {capsys.readouterr().err[-1500:]}"
        return
    else:
        rest = words[2:]
        try:
            code = main([words[1], "--help"])
        except SystemExit as exit_:  # argparse's own --help exits
            code = exit_.code
        assert code in (0, None), line
        help_text = capsys.readouterr().out
    missing = [flag for flag in _flags(rest) if not re.search(rf"(^|[\s,\[]){re.escape(flag)}\b", help_text)]
    assert not missing, f"{line}: --help does not list {missing}"
