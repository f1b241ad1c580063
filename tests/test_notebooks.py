"""The notebooks in notebooks/: each runs top to bottom at a small size, and each is stored without outputs.

Every notebook reads its size from environment variables in its parameter cell (PDRJAX_NOTEBOOK_WALKS,
PDRJAX_NOTEBOOK_SHORT, PDRJAX_NOTEBOOK_BOOTSTRAP) and ends in a cell of assertions, so a notebook that runs
but computes nonsense fails here too. The kernel is this interpreter's (ipykernel's ``python3`` kernel
runs ``sys.executable``).
"""

import os
from pathlib import Path

import nbformat
import pytest
from _paths import ROOT
from nbclient import NotebookClient

NOTEBOOK_DIR = ROOT / "notebooks"
NOTEBOOKS = sorted(NOTEBOOK_DIR.glob("*.ipynb"))

SMALL = {
    "PDRJAX_NOTEBOOK_WALKS": "2",
    "PDRJAX_NOTEBOOK_SHORT": "1",  # a 30 m lap instead of the paper's 350 m
    "PDRJAX_NOTEBOOK_BOOTSTRAP": "4",
    "PDRJAX_NOTEBOOK_SEED": "0",
    "PDRJAX_NOTEBOOK_FOLDS": "1",  # 03: one held-out direction (the swap repeats the same code)
}


def _kernel_env(out_dir: Path) -> dict[str, str]:
    # The run's compilation cache and XLA flags come from tests/conftest.py through the environment:
    # notebooks that compile the same program (the Monte Carlo's batch runner for the same session shape)
    # compile it once.
    env = dict(os.environ)
    env.update(SMALL)
    env.update(
        PDRJAX_NOTEBOOK_OUT=str(out_dir),  # figures go to the test's temporary folder, not outputs/
        MPLBACKEND="Agg",
        JAX_PLATFORMS="cpu",
        PYDEVD_DISABLE_FILE_VALIDATION="1",  # silences ipykernel's debugger warning about frozen modules
    )
    return env


def test_the_notebooks_are_found():
    assert {"01_reproduce_paper", "02_calibration_explorer", "04_monte_carlo_stress"} <= {
        p.stem for p in NOTEBOOKS
    }


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs_top_to_bottom(path, tmp_path):
    notebook = nbformat.read(path, as_version=4)
    client = NotebookClient(
        notebook,
        timeout=300,  # per cell
        kernel_name="python3",
        resources={"metadata": {"path": str(NOTEBOOK_DIR)}},  # the kernel's working directory
    )
    client.execute(env=_kernel_env(tmp_path))  # raises CellExecutionError with the failing cell's traceback
    last = [cell for cell in notebook.cells if cell.cell_type == "code"][-1]
    printed = "".join(output.get("text", "") for output in last.outputs if output.output_type == "stream")
    assert "checks passed" in printed, f"{path.name}: the last cell did not report its checks"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_is_stored_clean(path):
    notebook = nbformat.read(path, as_version=4)
    nbformat.validate(notebook)
    assert notebook.nbformat == 4
    for index, cell in enumerate(notebook.cells):
        where = f"{path.name}, cell {index}"
        if cell.cell_type == "code":
            assert cell.outputs == [], f"{where}: stored with outputs (clear them before committing)"
            assert cell.execution_count is None, f"{where}: stored with an execution count"
        assert "execution" not in cell.metadata, f"{where}: stored with execution timing metadata"
        # Notebooks read only the repository (data/, configs/), found from the working directory.
        assert "../" not in cell.source and "/shared" not in cell.source, (
            f"{where}: reads outside the repository"
        )
