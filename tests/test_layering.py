"""Imports flow one way between the package's parts, and no part reaches into another's privates.

Read from the source with ``ast`` (nothing is imported): every ``dgpirl_ppl``
import of every module, reduced to the part it comes from (``mdp``, ``gp``,
``models``, ...) and the name it takes.
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "dgpirl_ppl"

#: Which parts each part may import (a DAG: mdp and gp at the bottom, cli at the top).
ALLOWED = {
    "mdp": set(),
    "gp": set(),
    "likelihood": {"mdp"},
    "distributions": {"gp"},
    "models": {"mdp", "gp", "likelihood", "distributions"},
    "inference": {"mdp", "gp", "likelihood", "distributions", "models"},
    "worlds": {"mdp"},
    "baselines": {"mdp"},
    "plotting": {"mdp", "worlds"},
    "experiments": {
        "mdp",
        "gp",
        "likelihood",
        "distributions",
        "models",
        "inference",
        "worlds",
        "baselines",
        "plotting",
    },  # fmt: skip
    "cli": {"mdp", "worlds", "experiments", "plotting", "inference", "models"},
    "__init__": {"mdp", "likelihood"},  # the rest is imported lazily
    "_compat": set(),  # the fence around private JAX / NumPyro names: every part may use it
}
#: Parts every part may import.
BOTTOM = {"_compat"}


def _imports():
    """(part, module file, imported module, imported names) for every package import."""
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE).with_suffix("").parts
        part = rel[0] if len(rel) > 1 or rel[0] != "__init__" else "__init__"
        package = ["dgpirl_ppl", *rel[:-1]]
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package[: len(package) - (node.level - 1)]
                    module = ".".join(base + ([node.module] if node.module else []))
                else:
                    module = node.module or ""
                if module.split(".")[0] == "dgpirl_ppl":
                    yield part, path, module, [a.name for a in node.names]
            elif isinstance(node, ast.Import):
                for a in node.names:
                    if a.name.split(".")[0] == "dgpirl_ppl":
                        yield part, path, a.name, []


def _target(module: str, names: list[str]) -> set[str]:
    parts = module.split(".")
    return {parts[1]} if len(parts) > 1 else set(names)


def test_every_part_is_listed():
    files = {p.stem for p in PACKAGE.glob("*.py")}
    folders = {p.name for p in PACKAGE.iterdir() if p.is_dir() and not p.name.startswith("_")}
    assert files | folders == set(ALLOWED)


def test_imports_flow_one_way():
    wrong = sorted(
        f"{path.relative_to(PACKAGE)}: {part} imports {target}"
        for part, path, module, names in _imports()
        for target in _target(module, names) - {part}
        if target not in ALLOWED[part] | BOTTOM
    )
    assert not wrong, wrong


def test_no_part_imports_another_parts_private_names():
    """``from ..mdp._private import _helper`` across parts is a dependency nobody sees."""
    wrong = []
    for part, path, module, names in _imports():
        parts = module.split(".")
        if len(parts) < 2 or parts[1] == part:
            continue  # within a part, private modules are its own business
        private = [p for p in parts[2:] if p.startswith("_")]
        private += [n for n in names if n.startswith("_")]
        if private:
            wrong.append(f"{path.relative_to(PACKAGE)}: {module} {private}")
    assert not wrong, wrong


def test_modules_stay_small():
    """A module past 450 lines has taken on a second job (DESIGN-NOTES.md, "Modules by job")."""
    big = {
        str(p.relative_to(PACKAGE)): n
        for p in sorted(PACKAGE.rglob("*.py"))
        if (n := len(p.read_text().splitlines())) > 450
    }
    assert not big, f"modules over 450 lines: {big}"


#: The rooms of ``inference`` and the rooms each may import: the paper's
#: variational family at the bottom, the SVI engine on it, the posteriors on both.
INFERENCE_ROOMS = {
    "variational": set(),
    "engine": {"variational"},
    "posteriors": {"variational", "engine"},
}


def test_inference_rooms_flow_one_way():
    """Within ``inference``: variational <- engine <- posteriors (DESIGN-NOTES.md, "Modules by job")."""
    inference = PACKAGE / "inference"
    rooms = {p.name for p in inference.iterdir() if p.is_dir() and not p.name.startswith("_")}
    assert rooms == set(INFERENCE_ROOMS)
    loose = sorted(p.name for p in inference.glob("*.py") if p.name != "__init__.py")
    assert not loose, f"modules of inference outside its rooms: {loose}"
    wrong = []
    for part, path, module, _names in _imports():
        rel = path.relative_to(inference).parts if part == "inference" else ()
        if len(rel) < 2:
            continue  # inference/__init__.py gathers the public names of every room
        parts = module.split(".")
        if parts[:2] != ["dgpirl_ppl", "inference"] or len(parts) < 3:
            continue
        room, target = rel[0], parts[2]
        if target != room and target not in INFERENCE_ROOMS[room]:
            wrong.append(f"inference/{'/'.join(rel)}: {room} imports {target}")
    assert not wrong, wrong
