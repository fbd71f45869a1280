"""The notebook stays paired with its script and runs headless (at the tiny size)."""

import os

import jupytext
import nbclient
import nbformat

HERE = os.path.join(os.path.dirname(__file__), "..", "notebooks")
SCRIPT, NOTEBOOK = os.path.join(HERE, "reproduce_paper.py"), os.path.join(HERE, "reproduce_paper.ipynb")


def _cells(notebook):
    return [(cell.cell_type, cell.source.strip()) for cell in notebook.cells]


def test_notebook_is_paired_with_its_script():
    assert _cells(jupytext.read(SCRIPT)) == _cells(nbformat.read(NOTEBOOK, as_version=4)), (
        "notebooks/reproduce_paper.ipynb and .py differ: run `jupytext --sync notebooks/reproduce_paper.py`")


def test_notebook_runs_headless(tmp_path, monkeypatch):
    monkeypatch.setenv("BIRL_NOTEBOOK_SIZE", "tiny")
    monkeypatch.setenv("BIRL_NOTEBOOK_OUT", str(tmp_path))
    monkeypatch.setenv("JAX_PLATFORMS", "cpu")
    notebook = nbformat.read(NOTEBOOK, as_version=4)
    nbclient.NotebookClient(notebook, timeout=600, kernel_name="python3", resources={"metadata": {"path": HERE}}).execute()
    for name in ("figure2.png", "figure3.png", "metrics.npz"):
        assert (tmp_path / name).stat().st_size > 1000, name
    images = [out for cell in notebook.cells if cell.cell_type == "code" for out in cell.outputs
              if "image/png" in out.get("data", {})]
    assert len(images) == 2
