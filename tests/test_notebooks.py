"""Every notebook runs top to bottom (quick mode: SEMREG_NOTEBOOK_QUICK=1, tiny episodes)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))


def _classifier_available() -> bool:
    try:
        from semreg.classify.model import shipped_checkpoint_path
    except ImportError:
        return False
    return shipped_checkpoint_path("embedded").is_file()


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs(path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    if not _classifier_available():
        pytest.skip("the shipped embedded classifier checkpoint is not built yet")
    monkeypatch.setenv("SEMREG_NOTEBOOK_QUICK", "1")
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    nb = nbformat.read(path, as_version=4)
    client = nbclient.NotebookClient(
        nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(path.parent)}}
    )
    client.execute()
    errors = [
        o
        for cell in nb.cells
        if cell.cell_type == "code"
        for o in cell.get("outputs", [])
        if o.get("output_type") == "error"
    ]
    assert not errors, errors
    assert os.environ["SEMREG_NOTEBOOK_QUICK"] == "1"
