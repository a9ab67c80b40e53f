"""The notebooks run top to bottom (at toy sizes: ``G2P_NOTEBOOK_TINY=1``), in a fresh kernel,
from an empty folder; any cell that raises fails the test."""

import os
import pathlib

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = pathlib.Path(__file__).resolve().parents[1] / "notebooks"


@pytest.mark.parametrize("name", ["quickstart.ipynb", "new_task.ipynb"])
def test_the_notebook_runs_top_to_bottom(name, tmp_path, monkeypatch):
    monkeypatch.setenv("G2P_NOTEBOOK_TINY", "1")
    monkeypatch.setenv("JAX_PLATFORMS", "cpu")
    nb = nbformat.read(NOTEBOOKS / name, as_version=4)
    assert not any(c.get("outputs") for c in nb.cells if c.cell_type == "code"), (
        f"{name} is committed with outputs")
    NotebookClient(nb, timeout=600, kernel_name="python3",
                   resources={"metadata": {"path": str(tmp_path)}}).execute()
    # The runs went to the empty folder, where the notebook writes them.
    assert (tmp_path / "runs").is_dir(), os.listdir(tmp_path)
    streams = "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code"
                      for o in c.outputs if o.output_type == "stream")
    # Both notebooks print the student's final val evaluation, made after its whole budget.
    assert "student @100%" in streams, streams[-2000:]
