"""Every notebook in notebooks/ executes top to bottom (nbclient, kernel "python3", cwd notebooks/), so the
notebooks cannot rot; they write nothing into the checkout."""
from pathlib import Path

import pytest

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"
PATHS = sorted(NOTEBOOKS.glob("*.ipynb"))


def _tree(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*") if ".ipynb_checkpoints" not in p.parts}


def test_notebooks_exist():
    names = {p.name for p in PATHS}
    assert {"quickstart.ipynb", "multimodal_fusion.ipynb", "adding_a_modality.ipynb"} <= names


@pytest.mark.parametrize("path", PATHS, ids=[p.stem for p in PATHS])
def test_notebook_executes(path):
    pytest.importorskip("ipykernel", reason="executing notebooks needs ipykernel (dev extra)")
    nbclient = pytest.importorskip("nbclient", reason="executing notebooks needs nbclient (dev extra)")
    nbformat = pytest.importorskip("nbformat")
    nb = nbformat.read(path, as_version=4)
    assert nb.nbformat == 4
    before = _tree(NOTEBOOKS)
    client = nbclient.NotebookClient(nb, timeout=300, kernel_name="python3",
                                     resources={"metadata": {"path": str(NOTEBOOKS)}})
    client.execute()  # raises CellExecutionError naming the failing cell
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if o.output_type == "error"]
    assert not errors
    assert any(o.output_type in ("stream", "execute_result", "display_data")
               for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []))
    assert _tree(NOTEBOOKS) == before, "the notebook wrote files into notebooks/"
