"""The package's import graph has no cycles (read from the source by ``tests/import_graph.py``, imports inside
functions and under ``TYPE_CHECKING`` included), and every module imports on its own in a fresh interpreter."""

from __future__ import annotations

import subprocess
import sys

import pytest

from paths import ROOT, TESTS_DIR

sys.path.insert(0, str(TESTS_DIR))
import import_graph  # tests/import_graph.py, a script beside the tests


def test_the_import_graph_has_no_cycles() -> None:
    graph = import_graph.edges(import_graph.modules())
    assert len(graph) > 100 and "lfp_lightning.model.net" in graph["lfp_lightning.training.module"]
    assert import_graph.cycles(graph) == []


def test_the_cycle_finder_finds_a_cycle() -> None:
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert import_graph.cycles(graph) == [["a", "b", "c"]]


@pytest.mark.slow
def test_every_module_imports_on_its_own() -> None:
    names = sorted(import_graph.modules())
    code = (
        "import importlib, subprocess, sys\n"
        "failed = []\n"
        "for name in sys.argv[1:]:\n"
        "    done = subprocess.run([sys.executable, '-c', f'import {name}'], capture_output=True, text=True)\n"
        "    if done.returncode:\n"
        "        failed.append(name + ': ' + (done.stderr.strip().splitlines() or ['?'])[-1])\n"
        "print('\\n'.join(failed))\n"
    )
    done = subprocess.run([sys.executable, "-c", code, *names], capture_output=True, text=True, timeout=1800)
    assert done.returncode == 0 and done.stdout.strip() == "", done.stdout[-3000:] + done.stderr[-2000:]


def test_the_architecture_table_names_every_folder() -> None:
    """docs/architecture.md's folder table has a row for every package folder and every module at the root."""
    table = (ROOT / "docs" / "architecture.md").read_text()
    root = import_graph.SOURCE
    names = {
        f"{path.parent.relative_to(root).as_posix()}/" if path.name == "__init__.py" else path.name
        for path in import_graph.modules().values()
        if path.parent != root or path.name != "__init__.py"
        if path.name == "__init__.py" or path.parent == root
    }
    assert [name for name in sorted(names) if f"| `{name}` |" not in table] == []
