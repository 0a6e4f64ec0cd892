"""Execute the notebooks' paired scripts and store their outputs in the ``.ipynb`` files.

Each notebook is two files: ``notebooks/NN_name.py``, a jupytext percent-format
script that is the source (edit, lint and review it like any code), and
``NN_name.ipynb``, which holds the outputs of the script's last full run. The
``.ipynb`` metadata pairs the two (``jupytext.formats = "ipynb,py:percent"``),
so with jupytext installed an edit made in Jupyter is saved to both.
``tests/test_notebooks.py`` fails when a pair is out of sync, i.e. when the
script's cells are not the stored notebook's cells. Rebuild after every edit::

    python notebooks/_build.py            # execute all of them at full size, write the .ipynb
    python notebooks/_build.py 03 05      # only the notebooks whose names start so
    python notebooks/_build.py --small    # execute with DGPIRL_SMALL=1 (a quick check;
                                          # do not commit these outputs)
    python notebooks/_build.py --check    # list the pairs out of sync, execute nothing

Execution uses a kernel for the interpreter running this script (a kernelspec
written for ``sys.executable`` into a temporary folder), so it does not depend
on which ``python3`` kernelspec happens to be installed. The test suite
executes the stored notebooks the same way, with ``DGPIRL_SMALL=1``.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import jupytext
import nbformat

HERE = Path(__file__).resolve().parent
#: Seconds a cell may run at full size before execution is abandoned.
CELL_TIMEOUT = 1800
#: The scripts, in order; each ``NN_name.py`` pairs with ``NN_name.ipynb``.
SCRIPTS = sorted(p.name for p in HERE.glob("[0-9][0-9]_*.py"))
METADATA = {
    "jupytext": {"formats": "ipynb,py:percent"},
    "kernelspec": {"name": "python3", "display_name": "Python 3 (ipykernel)", "language": "python"},
    "language_info": {"name": "python"},
}


def from_script(path: Path) -> nbformat.NotebookNode:
    """The notebook that the percent script at ``path`` describes, without outputs.

    Cell ids are the cells' positions (``"cell-00"``, ...), so rebuilding an
    unchanged script gives an unchanged notebook.
    """
    nb = jupytext.read(path, fmt="py:percent")
    nb.nbformat, nb.nbformat_minor = 4, 5
    nb.metadata = nbformat.from_dict(METADATA)
    for i, cell in enumerate(nb.cells):
        cell.id = f"cell-{i:02d}"
        cell.metadata = nbformat.from_dict({})
    return nb


def differences(script: Path, notebook: Path) -> list[str]:
    """How the stored notebook's cells differ from its script's (empty: in sync)."""
    if not notebook.exists():
        return [f"{notebook.name} does not exist"]
    new = [(c.cell_type, c.source) for c in from_script(script).cells]
    old = [(c.cell_type, c.source) for c in nbformat.read(notebook, as_version=4).cells]
    out = [
        f"cell {i}: the script's {a[0]} cell differs from the notebook's {b[0]} cell"
        for i, (a, b) in enumerate(zip(new, old, strict=False))  # lengths: below
        if a != b
    ]
    if len(new) != len(old):
        out.append(f"the script has {len(new)} cells, the notebook {len(old)}")
    return out


def kernel_manager(kernel_dir: str):
    """A KernelManager whose "python3" kernel is this interpreter (``sys.executable``)."""
    from ipykernel.kernelspec import write_kernel_spec
    from jupyter_client.kernelspec import KernelSpecManager
    from jupyter_client.manager import KernelManager

    if not (Path(kernel_dir) / "python3").exists():
        write_kernel_spec(Path(kernel_dir) / "python3")
    specs = KernelSpecManager(kernel_dirs=[kernel_dir], ensure_native_kernel=False)
    return KernelManager(kernel_name="python3", kernel_spec_manager=specs)


def execute(
    nb: nbformat.NotebookNode, kernel_dir: str, workdir: Path, timeout: int = CELL_TIMEOUT
) -> None:
    """Run ``nb`` in place with this interpreter's kernel; ``CellExecutionError`` on an error.

    The test suite calls this too (``tests/test_notebooks.py``), with a shorter timeout.
    """
    from nbclient import NotebookClient

    km = kernel_manager(kernel_dir)
    client = NotebookClient(
        nb,
        km=km,
        kernel_name="python3",
        timeout=timeout,
        record_timing=False,
        resources={"metadata": {"path": str(workdir)}},
    )
    try:
        client.execute()
    finally:
        # a client given its kernel manager does not own the kernel: stop it here,
        # or every executed notebook leaves a kernel (and its JAX runtime) behind
        if km.has_kernel:
            km.shutdown_kernel(now=True)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("only", nargs="*", help="build the notebooks whose names start with these")
    p.add_argument("--small", action="store_true", help="execute with DGPIRL_SMALL=1")
    p.add_argument("--check", action="store_true", help="list the pairs out of sync and stop")
    args = p.parse_args(argv)
    names = [n for n in SCRIPTS if not args.only or any(n.startswith(o) for o in args.only)]
    if not names:
        raise SystemExit(f"no notebook script matches {args.only}; have {SCRIPTS}")
    if args.check:
        stale = {n: differences(HERE / n, HERE / n.replace(".py", ".ipynb")) for n in names}
        for name, diff in stale.items():
            print(f"{name}: " + ("in sync" if not diff else "; ".join(diff)))
        return 1 if any(stale.values()) else 0
    if args.small:
        os.environ["DGPIRL_SMALL"] = "1"
    else:
        os.environ.pop("DGPIRL_SMALL", None)
    os.environ.setdefault("PYDEVD_DISABLE_FILE_VALIDATION", "1")
    with tempfile.TemporaryDirectory() as kernel_dir:
        for name in names:
            t0 = time.perf_counter()
            nb = from_script(HERE / name)
            execute(nb, kernel_dir, HERE)
            path = HERE / name.replace(".py", ".ipynb")
            nbformat.write(nb, path)
            print(
                f"{path.name}: {time.perf_counter() - t0:.0f} s, {path.stat().st_size / 1024:.0f} KB",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
