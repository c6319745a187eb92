"""The calibration notebook runs top to bottom on its small setting (JAXSPH_NOTEBOOK_SMALL=1)."""

import pathlib

import nbformat
import pytest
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
    assert "resolution interval" in text and "bed datum: R_d = " in text  # section 4b
    assert (tmp_path / "calibration_notebook_out" / "rd_over_h_vs_depth.png").exists()


@pytest.mark.slow  # (3 minutes on the 2-core CPU, shared: one or two 2D stages of 30 s at 5 mm)
def test_the_notebooks_2d_section_calibrates_a_test_with_the_particle_solver(tmp_path,
                                                                            monkeypatch):
    nb = nbformat.read(NOTEBOOK, as_version=4)
    monkeypatch.setenv("JAXSPH_NOTEBOOK_SMALL", "1")
    monkeypatch.setenv("JAXSPH_NOTEBOOK_SPH", "1")
    client = NotebookClient(nb, timeout=3600, kernel_name="python3",
                            resources={"metadata": {"path": str(tmp_path)}})
    client.execute()
    text = "\n".join(o.get("text", "") for c in nb.cells if c.cell_type == "code"
                     for o in c.get("outputs", []) if o.get("output_type") == "stream")
    assert "2D particle solver: R_d = " in text and "2D stage(s)" in text
    line = next(t for t in text.splitlines() if t.startswith("2D particle solver"))
    mae = float(line.split("MAE_u = ")[1].split()[0])
    assert mae < 0.02  # m/s: a calibrated 2D profile, not a failed run (U is about 0.30)
    assert "2D gradient method: R_d = " in text and "the data's interval" in text
