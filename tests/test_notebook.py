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
    assert "constant law" in text and "(V): predicted U = " in text  # a law and a V test
    assert "leave-one-out, constant" in text
    assert "resolution interval" in text and "bed datum: R_d = " in text  # section 4b
    assert (tmp_path / "calibration_notebook_out" / "law_validation.png").exists()


@pytest.mark.slow
def test_the_notebooks_2d_section_calibrates_a_test_with_the_particle_solver(tmp_path,
                                                                            monkeypatch):
    """Guards the notebook's 2D section (section 7: the multi-fidelity search and the gradient
    method on S004H50 at 5 mm; about 3 minutes on the 2-core CPU). It fits the measured U (the
    bulk loss of a reconstruction), so that is what is checked: U within 1 % of the measured
    and R_d inside its members' interval. The MAE is printed against the reconstruction, whose
    shape is an assumed log law, as the command line's outputs label it."""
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
    rd = float(line.split("R_d = ")[1].split()[0])
    lo, hi = (float(v) for v in line.split("(members ")[1].split(" mm")[0].split(" .. "))
    assert lo <= rd <= hi
    u_error = float(line.split("m/s (")[1].split(" %")[0])
    assert abs(u_error) < 1.0  # per cent of the measured U; measured: see the note of the run
    assert "loss: bulk; MAE_u = " in text and "against the RECONSTRUCTION" in text
    assert "2D gradient method: R_d = " in text and "the data's interval" in text
