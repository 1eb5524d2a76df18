"""Every notebook in notebooks/ executes top to bottom (nbclient, kernel "python3", cwd notebooks/), so the
notebooks cannot rot; they write nothing into the checkout. They are committed executed (a reader browsing
them sees the outputs and figures), with small outputs; after editing one, re-execute it in place:

    .venv/bin/jupyter nbconvert --to notebook --execute --inplace notebooks/NAME.ipynb
"""
import copy
from pathlib import Path

import pytest

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"
PATHS = sorted(NOTEBOOKS.glob("*.ipynb"))
MAX_BYTES = 400_000  # committed with small outputs: low-dpi PNGs, no large tables


def _tree(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*") if ".ipynb_checkpoints" not in p.parts}


def _code(nb):
    return [c for c in nb.cells if c.cell_type == "code"]


def test_notebooks_exist():
    names = {p.name for p in PATHS}
    assert {"quickstart.ipynb", "multimodal_fusion.ipynb", "adding_a_modality.ipynb"} <= names


@pytest.mark.parametrize("path", PATHS, ids=[p.stem for p in PATHS])
def test_notebook_is_committed_executed_with_small_outputs(path):
    nbformat = pytest.importorskip("nbformat")
    nb = nbformat.read(path, as_version=4)
    cells = _code(nb)
    counts = [c.get("execution_count") for c in cells]
    assert counts == list(range(1, len(cells) + 1)), f"{path.name} is not committed executed top to bottom: {counts}"
    assert not [o for c in cells for o in c.get("outputs", []) if o.output_type == "error"]
    assert any(o.output_type in ("display_data", "execute_result") and "image/png" in o.get("data", {})
               for c in cells for o in c.get("outputs", [])), f"{path.name} shows no figure"
    assert path.stat().st_size < MAX_BYTES, f"{path.name} is {path.stat().st_size} bytes; keep its outputs small"


@pytest.mark.parametrize("path", PATHS, ids=[p.stem for p in PATHS])
def test_notebook_executes(path):
    pytest.importorskip("ipykernel", reason="executing notebooks needs ipykernel (dev extra)")
    nbclient = pytest.importorskip("nbclient", reason="executing notebooks needs nbclient (dev extra)")
    nbformat = pytest.importorskip("nbformat")
    committed = nbformat.read(path, as_version=4)
    nb = copy.deepcopy(committed)
    assert nb.nbformat == 4
    before = _tree(NOTEBOOKS)
    client = nbclient.NotebookClient(nb, timeout=300, kernel_name="python3",
                                     resources={"metadata": {"path": str(NOTEBOOKS)}})
    client.execute()  # raises CellExecutionError naming the failing cell
    errors = [o for c in _code(nb) for o in c.get("outputs", []) if o.output_type == "error"]
    assert not errors
    assert any(o.output_type in ("stream", "execute_result", "display_data")
               for c in _code(nb) for o in c.get("outputs", []))
    assert _tree(NOTEBOOKS) == before, "the notebook wrote files into notebooks/"
    # the committed outputs belong to these sources: the same cells show something (re-execute after editing)
    shows = [bool(c.get("outputs")) for c in _code(nb)]
    assert shows == [bool(c.get("outputs")) for c in _code(committed)], \
        f"{path.name}: committed outputs are stale; re-execute it (see this module's docstring)"
