"""Every notebook runs top to bottom without an error (do-mpc lets broken ones publish; we do not),
writes its figure, and is committed without outputs.

Small parameters: a notebook's first code cell tagged ``parameters`` holds its size knobs
(upper-case names); as papermill does, the test inserts a cell right after it that overrides
them (``SMALL`` below), so the whole notebooks test stays around two minutes on two cores. The
notebooks' own assertions check the figures' shapes against the paper's claims.
"""

from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = sorted((Path(__file__).resolve().parents[2] / "notebooks").glob("*.ipynb"))

# per notebook: the overrides injected after its parameters cell (notebooks without one run as they are)
SMALL = {
    "lm_vs_ipopt": {"N_PROBLEMS": 6, "N_SIZES": (3, 8, 16), "N_PER_SIZE": 2, "ALPHAS": (0.0, 0.05, 1.0),
                    "N_PLUGIN_PROBLEMS": 3, "TOLERANCES": (1e-4, 1e-8), "WHERE_OFFSETS_M": (0.0, 2.0)},
    "paper_reproduction": {"N_STARTS": 20, "SEEDS": 2, "DURATION_S": 120.0, "FIG9_DURATION_S": 200.0,
                           "FLOW_T_S": 60.0},
    "energy_tradeoff": {"SEEDS": 2, "DURATION_S": 120.0, "ALPHAS": (0.0, 0.2, 2.0)},
}


def parameters_cell(notebook) -> int | None:
    """Index of the cell tagged ``parameters`` (papermill's convention), or None."""
    for k, cell in enumerate(notebook.cells):
        if "parameters" in cell.get("metadata", {}).get("tags", []):
            return k
    return None


def with_small_parameters(notebook, overrides: dict):
    """The notebook with a cell assigning ``overrides`` inserted after its parameters cell."""
    k = parameters_cell(notebook)
    if not overrides:
        return notebook
    assert k is not None, "a notebook with SMALL overrides needs a cell tagged 'parameters'"
    unknown = [name for name in overrides if f"{name} =" not in notebook.cells[k].source]
    assert not unknown, f"overrides {unknown} are not set in the parameters cell"
    source = "# injected by tests/notebooks/test_notebooks.py\n" + "\n".join(
        f"{name} = {value!r}" for name, value in overrides.items())
    notebook.cells.insert(k + 1, nbformat.v4.new_code_cell(source, metadata={"tags": ["injected-parameters"]}))
    return notebook


def test_there_are_notebooks():
    assert {"planner_backends", "lm_vs_ipopt", "paper_reproduction", "energy_tradeoff"} <= {p.stem for p in NOTEBOOKS}


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_is_stripped(path):
    """Outputs and execution counts are not committed."""
    notebook = nbformat.read(path, as_version=4)
    code = [c for c in notebook.cells if c.cell_type == "code"]
    assert all(not c.outputs and c.execution_count is None for c in code), f"{path.name}: strip its outputs"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_executes(path, tmp_path):
    notebook = with_small_parameters(nbformat.read(path, as_version=4), SMALL.get(path.stem, {}))
    NotebookClient(notebook, timeout=300, kernel_name="python3",
                   resources={"metadata": {"path": str(tmp_path)}}).execute()
    assert (tmp_path / f"{path.stem}.png").exists()
