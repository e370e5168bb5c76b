"""docs/notebook.ipynb runs top to bottom (nbclient, the venv's kernel) on its own small runs:
no cell fails (its last cell asserts the netCDF round trip) and every plotting cell draws."""

from __future__ import annotations

from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

NOTEBOOK = Path(__file__).resolve().parents[1] / "docs" / "notebook.ipynb"
#: seconds a cell may take (the whole notebook takes about 20 s on one core)
CELL_TIMEOUT_S = 60


def test_the_notebook_runs_and_draws(tmp_path, monkeypatch):
    monkeypatch.setenv("INSALIGN_NOTEBOOK_DIR", str(tmp_path))
    nb = nbformat.read(NOTEBOOK, as_version=4)
    nbclient.NotebookClient(nb, timeout=CELL_TIMEOUT_S, kernel_name="python3",
                            resources={"metadata": {"path": str(tmp_path)}}).execute()
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert not [o for c in code for o in c.outputs if o.output_type == "error"]
    plotting = [c for c in code if ".plot" in c.source or "plt.subplots" in c.source]
    assert len(plotting) >= 3
    for c in plotting:
        assert any("image/png" in o.get("data", {}) for o in c.outputs), c.source[:60]
    assert (tmp_path / "no-magnetometer.nc").exists() and (tmp_path / "log.aligned.h5").exists()
