"""The notebooks in ``notebooks/`` run top to bottom, at small sizes, and use public names only.

Each notebook is read from disk and executed in memory (the stored outputs are
not touched) with ``DGPIRL_SMALL=1`` in the kernel's environment, which every
notebook reads to pick tiny worlds and few steps. Any cell that raises fails
the test, with the cell's traceback in the message.

Each notebook's source is its jupytext percent script ``NN_name.py``; the
``.ipynb`` beside it keeps the outputs of the script's last full run, and a
test fails when the two are out of sync. Execution is ``notebooks/_build.py``'s own ``execute``, with a shorter cell
timeout. The kernel is the interpreter running the tests: a kernelspec named
``python3`` is written for ``sys.executable`` (``ipykernel.kernelspec.
write_kernel_spec``) into a temporary folder, and the kernel manager looks
only there. A ``python3`` kernelspec installed for the user or the system,
which may point at another Python, is never used.
"""

from __future__ import annotations

import ast
import importlib
import importlib.util
import re
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
pytest.importorskip("nbclient")
pytest.importorskip("ipykernel.kernelspec")

NOTEBOOK_DIR = Path(__file__).resolve().parents[1] / "notebooks"
# The builder's executor (kernel = this interpreter), loaded from its file.
_spec = importlib.util.spec_from_file_location("_build", NOTEBOOK_DIR / "_build.py")
_build = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_build)
NOTEBOOKS = [
    "01_quickstart.ipynb",
    "02_model_variants.ipynb",
    "03_inference_schemes.ipynb",
    "04_posterior_diagnostics.ipynb",
    "05_latent_space.ipynb",
    "06_your_environment.ipynb",
]
#: Seconds one cell may take in the small run (the slowest takes well under a minute).
CELL_TIMEOUT = 300
#: The stored notebooks, outputs included, stay small enough to read and review.
MAX_BYTES = 400 * 1024
#: The lazily imported submodules of ``dgpirl_ppl`` (see its ``__getattr__``).
SUBMODULES = ("worlds", "gp", "models", "inference", "baselines", "experiments", "plotting")


@pytest.fixture(scope="module")
def kernel_dir(tmp_path_factory) -> str:
    # notebooks/_build.py writes the kernelspec for this interpreter on first use
    return str(tmp_path_factory.mktemp("kernels"))


def _read(name: str):
    return nbformat.read(NOTEBOOK_DIR / name, as_version=4)


def _code(cell) -> str:
    """A code cell's source with IPython magics (``%...``, ``!...``) blanked out."""
    lines = cell.source.splitlines()
    return "\n".join("" if line.lstrip().startswith(("%", "!")) else line for line in lines)


def test_every_notebook_is_listed():
    assert sorted(p.name for p in NOTEBOOK_DIR.glob("*.ipynb")) == NOTEBOOKS
    assert [n.replace(".py", ".ipynb") for n in _build.SCRIPTS] == NOTEBOOKS


@pytest.mark.parametrize("name", NOTEBOOKS)
def test_notebook_is_in_sync_with_its_script(name):
    """The script ``NN_name.py`` is the source: the stored notebook has exactly its cells."""
    script = NOTEBOOK_DIR / name.replace(".ipynb", ".py")
    diff = _build.differences(script, NOTEBOOK_DIR / name)
    assert not diff, (
        f"{name} is out of sync with {script.name} ({'; '.join(diff)}): rebuild "
        f"it with python notebooks/_build.py {name[:2]}"
    )
    stored = _read(name)
    assert stored.metadata["jupytext"]["formats"] == "ipynb,py:percent"  # paired in Jupyter
    assert [c.id for c in stored.cells] == [f"cell-{i:02d}" for i in range(len(stored.cells))]


def test_out_of_sync_pairs_are_detected(tmp_path):
    """An edit of the script alone, or a cell added, is reported cell by cell."""
    script = NOTEBOOK_DIR / "01_quickstart.py"
    text = script.read_text()
    stored = NOTEBOOK_DIR / "01_quickstart.ipynb"
    edited = tmp_path / "01_quickstart.py"
    edited.write_text(text.replace("# # Quickstart", "# # Quick start", 1))
    assert _build.differences(edited, stored) == [
        "cell 0: the script's markdown cell differs from the notebook's markdown cell"
    ]
    edited.write_text(text + "\n# %%\nprint('one more cell')\n")
    n = len(_read("01_quickstart.ipynb").cells)
    assert _build.differences(edited, stored) == [f"the script has {n + 1} cells, the notebook {n}"]


@pytest.mark.parametrize("name", NOTEBOOKS)
def test_notebook_runs_small(name, kernel_dir, tmp_path, monkeypatch):
    # The kernel inherits this process's environment.
    monkeypatch.setenv("DGPIRL_SMALL", "1")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.setenv("PYDEVD_DISABLE_FILE_VALIDATION", "1")
    nb = _read(name)
    # raises CellExecutionError (with the traceback) on an error cell
    _build.execute(nb, kernel_dir, tmp_path, timeout=CELL_TIMEOUT)
    errors = [o for c in nb.cells for o in c.get("outputs", []) if o.output_type == "error"]
    assert not errors


@pytest.mark.parametrize("name", NOTEBOOKS)
def test_notebook_layout(name):
    """A markdown introduction, then the small-size switch; stored outputs, no errors, small."""
    nb = _read(name)
    assert nb.cells[0].cell_type == "markdown" and nb.cells[0].source.startswith("# ")
    first = nb.cells[1]
    assert first.cell_type == "code"
    assert 'SMALL = os.environ.get("DGPIRL_SMALL") == "1"' in first.source
    assert 'jax.config.update("jax_enable_x64", True)' in first.source
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert not [o for c in code for o in c.outputs if o.output_type == "error"]
    size = (NOTEBOOK_DIR / name).stat().st_size
    assert size < MAX_BYTES, f"{name} is {size // 1024} KB"
    if not any(c.execution_count for c in code):
        pytest.skip(f"{name}: outputs not stored yet; rebuild with python notebooks/_build.py")
    assert all(c.execution_count for c in code), "store the notebook executed (notebooks/_build.py)"


def _public(module: str) -> set[str]:
    mod = importlib.import_module(module)
    names = set(getattr(mod, "__all__", ()))
    if module == "dgpirl_ppl":
        names |= set(SUBMODULES) | {"__version__"}
    return names


def _attribute_chain(node: ast.AST) -> list[str] | None:
    """``dp.a.b`` -> ["dp", "a", "b"]; None for anything but a name followed by attributes."""
    parts = []
    while isinstance(node, ast.Attribute):
        parts.append(node.attr)
        node = node.value
    if not isinstance(node, ast.Name):
        return None
    return [node.id, *reversed(parts)]


@pytest.mark.parametrize("name", NOTEBOOKS)
def test_notebook_uses_public_names(name):
    """Imports from dgpirl_ppl and ``dp.x.y`` chains name only what the modules' ``__all__`` lists."""
    aliases: dict[str, str] = {}  # local name -> dgpirl_ppl module it stands for
    problems = []
    trees = [ast.parse(_code(c)) for c in _read(name).cells if c.cell_type == "code"]
    for tree in trees:
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                for a in node.names:
                    if a.name.split(".")[0] == "dgpirl_ppl":
                        if any(part.startswith("_") for part in a.name.split(".")):
                            problems.append(a.name)
                        aliases[a.asname or a.name] = a.name
            elif isinstance(node, ast.ImportFrom) and (node.module or "").startswith("dgpirl_ppl"):
                module = node.module
                if any(part.startswith("_") for part in module.split(".")):
                    problems.append(module)
                    continue
                public = _public(module)
                for a in node.names:
                    if a.name not in public:
                        problems.append(f"{module}.{a.name}")
                    elif a.name in SUBMODULES and module == "dgpirl_ppl":
                        aliases[a.asname or a.name] = f"dgpirl_ppl.{a.name}"
    for tree in trees:
        for node in ast.walk(tree):
            chain = _attribute_chain(node) if isinstance(node, ast.Attribute) else None
            if not chain or chain[0] not in aliases:
                continue
            module = aliases[chain[0]]
            for attr in chain[1:]:
                if attr not in _public(module):
                    problems.append(f"{module}.{attr}")
                    break
                if module == "dgpirl_ppl" and attr in SUBMODULES:
                    module = f"dgpirl_ppl.{attr}"
                elif f"{module}.{attr}" in ("dgpirl_ppl.mdp",):
                    module = f"{module}.{attr}"
                else:
                    break  # a class or function: its attributes are its own business
    assert not problems, f"{name} uses non-public names: {sorted(set(problems))}"


@pytest.mark.parametrize("name", NOTEBOOKS)
def test_notebook_has_no_private_access(name):
    """No ``._private`` attribute anywhere in the code cells (dunders aside)."""
    found = []
    for cell in _read(name).cells:
        if cell.cell_type == "code":
            found += re.findall(r"\.(_[A-Za-z]\w*)", _code(cell))
    assert not [f for f in found if not (f.startswith("__") and f.endswith("__"))], found


def test_stored_outputs_are_from_the_full_run():
    """The stored outputs come from a run without DGPIRL_SMALL (the first cell prints which)."""
    missing = []
    for name in NOTEBOOKS:
        first = _read(name).cells[1]
        if not first.outputs:
            missing.append(name)
            continue
        text = "".join(o.get("text", "") for o in first.outputs if o.output_type == "stream")
        assert "full run" in text, f"{name}: rebuild with python notebooks/_build.py (not --small)"
    if missing:
        pytest.skip(
            f"outputs not stored yet for {missing}; rebuild with python notebooks/_build.py"
        )
