"""The calibration notebook runs top to bottom on its small setting (JAXSPH_NOTEBOOK_SMALL=1)."""

import pathlib

import nbformat
from nbclient import NotebookClient

NOTEBOOK = pathlib.Path(__file__).parents[1] / "notebooks" / "calibrate_roughness.ipynb"


def test_calibration_notebook_runs_top_to_bottom_on_its_small_setting(tmp_path, monkeypatch):
    nb = nbformat.read(NOTEBOOK, as_version=4)
    tagged = [c for c in nb.cells if "parameters" in c.get("metadata", {}).get("tags", [])]
    assert len(tagged) == 1 and "JAXSPH_NOTEBOOK_SMALL" in tagged[0].source
    monkeypatch.setenv("JAXSPH_NOTEBOOK_SMALL", "1")
    client = NotebookClient(nb, timeout=300, kernel_name="python3",
                            resources={"metadata": {"path": str(tmp_path)}})
    client.execute()  # raises CellExecutionError, with the cell and its traceback, on failure
    text = "\n".join(o.get("text", "") for c in nb.cells if c.cell_type == "code"
                     for o in c.get("outputs", []) if o.get("output_type") == "stream")
    assert "RECONSTRUCTION" in text
    assert "R_d/H = " in text and "(V): calibrated" in text  # the power law and a V test
    assert (tmp_path / "calibration_notebook_out" / "rd_over_h_vs_depth.png").exists()
