"""Every notebook under ``notebooks/`` runs top to bottom in a fresh kernel; a failing cell fails.

The kernel is ipykernel's ``python3`` spec: jupyter_client starts it with this interpreter
(``sys.executable``), so it sees the same packages as the test. Its working directory is the repo
root, so ``import merge_rl`` works without installation. A notebook's ``parameters`` cell (as
papermill tags it) may be overridden here: extra assignments are injected right after it, e.g.
to send training runs to the test's temporary folder instead of ``runs/``.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))


def _inject_parameters(nb, values: dict) -> None:
    """Add ``NAME = value`` lines in a new cell after the ``parameters`` cell (papermill's way)."""
    if not values:
        return
    lines = "\n".join(f"{k} = {v!r}" for k, v in values.items())
    cell = nbformat.v4.new_code_cell("# injected by tests/test_notebooks.py\n" + lines)
    cell.metadata["tags"] = ["injected-parameters"]
    for i, c in enumerate(nb.cells):
        if "parameters" in c.get("metadata", {}).get("tags", []):
            nb.cells.insert(i + 1, cell)
            return
    nb.cells.insert(0, cell)


def test_notebooks_found():
    assert NOTEBOOKS, "no notebooks under notebooks/"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_committed_clean(path):
    """Committed with outputs cleared (small diffs, no stale results)."""
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    for cell in nb.cells:
        if cell.cell_type == "code":
            assert not cell.outputs and cell.execution_count is None, f"{path.name}: outputs not cleared"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_executes(path, tmp_path, monkeypatch):
    monkeypatch.setenv("MPLBACKEND", "Agg")
    # the kernel imports merge_rl from the repo even when the package is not installed
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")])))
    nb = nbformat.read(path, as_version=4)
    _inject_parameters(nb, {"RUN_DIR": str(tmp_path / "run")} if "RUN_DIR" in _parameters_source(nb) else {})
    client = nbclient.NotebookClient(
        nb, kernel_name="python3", timeout=600, resources={"metadata": {"path": str(ROOT)}}
    )
    # the kernel must run this interpreter (jupyter_client maps the spec's "python" to sys.executable)
    check = nbformat.v4.new_code_cell(
        "import os as _os, sys as _sys\n"
        f"assert _os.path.realpath(_sys.executable) == {os.path.realpath(sys.executable)!r}, _sys.executable"
    )
    nb.cells.insert(0, check)
    client.execute()  # raises CellExecutionError naming the failing cell
    if os.environ.get("MERGE_RL_KEEP_NOTEBOOKS"):  # keep the executed copy to look at
        nbformat.write(nb, Path(os.environ["MERGE_RL_KEEP_NOTEBOOKS"]) / path.name)


def _parameters_source(nb) -> str:
    return "\n".join(c.source for c in nb.cells if "parameters" in c.get("metadata", {}).get("tags", []))
