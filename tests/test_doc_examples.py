"""The code examples of the README and the docs pages run, as written, at a small size.

Every ```` ```python ```` block of a page runs, in order, in one namespace per
page (a page's later blocks use its earlier ones' names). The only changes are
the sizes in :data:`SMALL` (worlds, demonstrations and steps made small, so the
suite stays fast) and a page's :data:`PRELUDE` (the names a page takes from the
text around it, e.g. ``features`` and ``mdp``). A block that is a sketch of an
API rather than a program is fenced ```` ```text ```` instead.
"""

from __future__ import annotations

import contextlib
import io
import re
import warnings
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = ["README.md", *sorted(str(p.relative_to(ROOT)) for p in (ROOT / "docs").glob("*.md"))]

_WORLD = """
import jax
import dgpirl_ppl as dp
world = dp.worlds.objectworld(size=6, seed=0)
features, mdp = world.features, world.mdp
demos = world.sample_demonstrations(jax.random.PRNGKey(0), num=4, length=6)
new_features = dp.worlds.objectworld(size=5, seed=1).features
"""

#: Names a page's examples take from its prose.
PRELUDE = {
    "docs/many_fits.md": "import jax\nimport dgpirl_ppl as dp\n",
    "docs/your_environment.md": "import jax\nimport dgpirl_ppl as dp\n",
    "docs/your_model.md": _WORLD,
    "docs/getting_started.md": _WORLD,
    "docs/concepts.md": _WORLD,
}

#: Pages whose examples run at their own size, so that the values their comments
#: print (``print(x)  # 0.024``) are checked.
AS_WRITTEN = {"docs/your_environment.md"}

#: (pattern, replacement) applied to every other page's code: small worlds, few steps.
SMALL = [
    (r"size=(16|32|64)", "size=6"),
    (r"num=(16|32|64)", "num=4"),
    (r"range\(8\)", "range(2)"),
    (r"steps=(200|300|500)", "steps=20"),
    (r"rm\.sample\(1000", "rm.sample(20"),
]


def _blocks(page: str) -> list[str]:
    text = (ROOT / page).read_text()
    return re.findall(r"^```python\n(.*?)^```", text, flags=re.S | re.M)


def _small(code: str) -> str:
    for pattern, replacement in SMALL:
        code = re.sub(pattern, replacement, code)
    # run_method without steps= fits for its recommended 500: make those small too
    nested = r"(?:[^()]|\((?:[^()]|\([^()]*\))*\))"  # two levels of parentheses inside
    return re.sub(rf"(run_method(?:_batch)?\({nested}*?)\)", _few_steps, code)


def _few_steps(match: re.Match) -> str:
    call = match.group(1)
    return call + ")" if "steps=" in call else call + ", steps=20)"


@pytest.mark.parametrize("page", [p for p in PAGES if _blocks(p)])
def test_the_pages_examples_run(page):
    if "gymnasium" in "".join(_blocks(page)):
        pytest.importorskip("gymnasium")
    namespace: dict = {"__name__": "__doc_example__"}
    exec(PRELUDE.get(page, ""), namespace)
    for k, code in enumerate(_blocks(page)):
        small = code if page in AS_WRITTEN else _small(code)
        out = io.StringIO()
        with contextlib.redirect_stdout(out), warnings.catch_warnings():
            warnings.simplefilter("ignore")  # ConvergenceWarning at a few steps is expected
            try:
                exec(compile(small, f"{page} example {k + 1}", "exec"), namespace)
            except Exception as err:
                raise AssertionError(f"{page}, example {k + 1} failed:\n{small}") from err
        if page in AS_WRITTEN:
            _check_printed(code, out.getvalue(), page)


def _check_printed(code: str, printed: str, page: str) -> None:
    """Each ``print(...)  # 0.024`` line printed a number that rounds to its comment's."""
    said = [m.group(1) for m in re.finditer(r"^print\(.*\)\s*#\s*(-?\d+\.\d+)", code, re.M)]
    got = [float(v) for v in re.findall(r"-?\d+\.\d+(?:e-?\d+)?", printed)]
    assert len(got) >= len(said), (page, printed)
    for claim, value in zip(said, got, strict=False):
        digits = len(claim.split(".")[1])
        assert f"{value:.{digits}f}" == claim, f"{page} says {claim}, the code printed {value}"


def test_few_steps_are_added_only_where_none_are_given():
    assert _small('run_method("dgpirl", f, m, d)') == 'run_method("dgpirl", f, m, d, steps=20)'
    assert _small("run_method(f(x), m, steps=5)") == "run_method(f(x), m, steps=5)"
    assert _small("run_method_batch(m, p, seeds=list(range(8)))") == (
        "run_method_batch(m, p, seeds=list(range(2)), steps=20)"
    )
