"""The API reference, generated from each public package's ``__all__``.

``.. public-api:: dgpirl_ppl.models`` renders the package's docstring, a
summary table and one autodoc entry for every name in the package's
``__all__``, addressed through the package (``dgpirl_ppl.models.dgpirl``),
never through the private module that defines it, so that moving a name
between a package's modules changes nothing here.

A name exported by several public packages (``dgpirl_ppl.occupancy`` is
``dgpirl_ppl.mdp.occupancy``) is indexed once, at its *home*: the first
package of :data:`PACKAGES` that exports it. The other packages render the
same entry with ``:no-index:`` and a line naming the home, so that every
package page lists every one of its names and cross-references go to one
place.

Every name is checked as it is rendered, and each failure is a Sphinx
warning (an error under ``-W``):

* a function, class or constant without a docstring (a constant's is a
  ``#:`` comment above its assignment);
* a function or class that takes arguments without an ``Args:`` section
  (``Arguments:``, ``Parameters:``, ``Keyword Args:``, or, for a class,
  ``Attributes:``, in the class's or its ``__init__``'s docstring);
* a function that returns something (no ``-> None``) without a
  ``Returns:`` (or ``Yields:``) section.

At the end of reading, a package of :data:`REQUIRED` that no page rendered is
a warning too.
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.util
import inspect
import pkgutil
import re
import types
from pathlib import Path

from docutils import nodes
from docutils.statemachine import StringList
from sphinx.util import logging
from sphinx.util.docutils import SphinxDirective
from sphinx.util.nodes import nested_parse_with_titles

logger = logging.getLogger(__name__)

#: The public packages, most specific first: a name's home is the first that exports it.
PACKAGES = (
    "dgpirl_ppl.mdp",
    "dgpirl_ppl.gp",
    "dgpirl_ppl.worlds",
    "dgpirl_ppl.models",
    "dgpirl_ppl.inference",
    "dgpirl_ppl.experiments",
    "dgpirl_ppl.baselines",
    "dgpirl_ppl.plotting",
    "dgpirl_ppl",
)
#: The packages the reference must render.
REQUIRED = PACKAGES

_ARGS = re.compile(
    r"^\s*(Args|Arguments|Parameters|Params|Keyword Args|Keyword Arguments|Other Parameters):\s*$",
    re.M,
)
_ATTRS = re.compile(r"^\s*(Attributes|Fields):\s*$", re.M)
_RETURNS = re.compile(r"^\s*(Returns|Return|Yields|Yield):\s*$", re.M)


def _package(name: str) -> types.ModuleType:
    return importlib.import_module(name)


def _exports(package: str) -> list[str]:
    mod = _package(package)
    names = getattr(mod, "__all__", None)
    if names is None:
        raise ValueError(f"{package} has no __all__")
    return list(names)


def _is_api_object(obj) -> bool:
    """Whether identity says which package a name belongs to (not an int, str, ...)."""
    return inspect.isclass(obj) or callable(obj) or inspect.ismodule(obj)


def home(package: str, name: str) -> str:
    """The package that indexes ``package.name``: the first of PACKAGES exporting it."""
    obj = getattr(_package(package), name)
    if not _is_api_object(obj):
        return package
    for candidate in PACKAGES:
        mod = _package(candidate)
        for other in getattr(mod, "__all__", ()):
            if other == name and getattr(mod, other, None) is obj:
                return candidate
    return package


def _kind(obj) -> str:
    if inspect.ismodule(obj):
        return "module"
    if inspect.isclass(obj):
        if issubclass(obj, BaseException):
            return "exception"
        return "class"
    if callable(obj):
        return "function"
    return "data"


def _relative(path: str) -> str:
    try:
        return str(Path(path).resolve().relative_to(Path(__file__).resolve().parents[2]))
    except ValueError:
        return path


def _source(obj, package: str | None = None, name: str | None = None) -> str:
    """``file:line`` of a function or class; for a constant, the module assigning it."""
    if _kind(obj) == "data" and package and name:
        return _assigned_in(package, name) or package
    try:
        path = inspect.getsourcefile(inspect.unwrap(obj))
        _, line = inspect.getsourcelines(inspect.unwrap(obj))
    except (TypeError, OSError):
        return "?"
    return f"{_relative(path)}:{line}"


def _submodules(package: str) -> list[str]:
    pkg = _package(package)
    modules = [pkg.__name__]
    if hasattr(pkg, "__path__"):
        modules += [m.name for m in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + ".")]
    return modules


def _assigned_in(package: str, name: str) -> str | None:
    """The file (of the package's modules) with a top-level ``name = ...``, if any."""
    pattern = re.compile(rf"^{re.escape(name)}\s*(:[^=]*)?=", re.M)
    for modname in _submodules(package):
        spec = importlib.util.find_spec(modname)
        if spec is None or not spec.origin or not spec.origin.endswith(".py"):
            continue
        if pattern.search(Path(spec.origin).read_text()):
            return _relative(spec.origin)
    return None


def _data_doc(package: str, name: str, obj) -> tuple[str | None, str]:
    """The ``#:`` comment of a constant and the file that has it, from the package's modules."""
    from sphinx.pycode import ModuleAnalyzer

    for modname in _submodules(package):
        try:
            mod = importlib.import_module(modname)
        except Exception:  # pragma: no cover - an optional dependency's module
            continue
        if getattr(mod, name, _MISSING) is not obj:
            continue
        try:
            docs = ModuleAnalyzer.for_module(modname).find_attr_docs()
        except Exception:
            continue
        if ("", name) in docs:
            return "\n".join(docs[("", name)]).strip(), modname
    return None, package


_MISSING = object()


def _has_parameters(func) -> bool:
    try:
        sig = inspect.signature(func)
    except (TypeError, ValueError):
        return False
    params = [p for p in sig.parameters.values() if p.name not in ("self", "cls")]
    return bool(params)


def _returns_something(func) -> bool:
    try:
        sig = inspect.signature(func)
    except (TypeError, ValueError):
        return True
    ann = sig.return_annotation
    return ann not in (None, "None", type(None))


def problems(package: str, name: str) -> list[str]:
    """What the docstring of ``package.name`` lacks (empty when nothing)."""
    obj = getattr(_package(package), name)
    kind = _kind(obj)
    if kind == "module":
        return [] if (obj.__doc__ or "").strip() else ["the module has no docstring"]
    if kind == "data":
        doc, _ = _data_doc(package, name, obj)
        return [] if doc else ["the constant has no '#:' doc comment where it is assigned"]
    if kind in ("class", "exception"):
        doc = obj.__dict__.get("__doc__") or ""
        if not doc.strip() or _generated_doc(obj, doc):
            return ["the class has no docstring"]
        init = obj.__dict__.get("__init__")
        init_doc = (getattr(init, "__doc__", None) or "") if init else ""
        if (
            kind == "class"
            and _takes_arguments(obj)
            and not (_ARGS.search(doc) or _ATTRS.search(doc) or _ARGS.search(init_doc))
        ):
            return [
                "the class takes arguments but its docstring has no Args: (or Attributes:) section"
            ]
        return []
    doc = inspect.getdoc(obj) or ""
    if not doc.strip():
        return ["the function has no docstring"]
    out = []
    if _has_parameters(obj) and not _ARGS.search(doc):
        out.append("the function takes arguments but its docstring has no Args: section")
    if _returns_something(obj) and not _RETURNS.search(doc):
        out.append("the function returns a value but its docstring has no Returns: section")
    return out


def _generated_doc(cls, doc: str) -> bool:
    """A docstring Python wrote (a NamedTuple's ``X(a, b)``, a dataclass's signature)."""
    return doc.strip().startswith(f"{cls.__name__}(")


def _takes_arguments(cls) -> bool:
    if dataclasses.is_dataclass(cls) or hasattr(cls, "_fields"):
        return True
    init = cls.__dict__.get("__init__")
    if init is None:
        for base in cls.__mro__[1:]:
            if base is object or base.__module__.split(".")[0] in ("builtins",):
                break
            if "__init__" in base.__dict__ and base.__module__.startswith("dgpirl_ppl"):
                init = base.__dict__["__init__"]
                break
    if init is None:
        return False
    try:
        params = list(inspect.signature(init).parameters.values())[1:]
    except (TypeError, ValueError):
        return False
    return any(p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD) for p in params)


def _entry(package: str, name: str, indexed: bool) -> list[str]:
    """The reST of one name's entry."""
    obj = getattr(_package(package), name)
    kind = _kind(obj)
    full = f"{package}.{name}"
    flag = [] if indexed else ["   :no-index:"]
    if kind == "module":
        return [
            f".. py:data:: {name}",
            f"   :module: {package}",
            "   :no-index:",
            "",
            f"   The subpackage :mod:`{obj.__name__}` (:doc:`its reference <{_page(obj.__name__)}>`).",
            "",
        ]
    if kind == "data":
        doc, _ = _data_doc(package, name, obj)
        value = _short_repr(obj)
        lines = [f".. py:data:: {name}", f"   :module: {package}", *flag]
        if value:
            lines.append(f"   :value: {value}")
        lines.append("")
        for line in (doc or "").splitlines():
            lines.append(f"   {line}" if line else "")
        return [*lines, ""]
    directive = {"class": "autoclass", "exception": "autoexception", "function": "autofunction"}[
        kind
    ]
    lines = [f".. {directive}:: {full}", *flag]
    if kind in ("class", "exception"):
        lines += ["   :members:"]
        if kind == "exception" or obj.__bases__ != (object,):
            lines += ["   :show-inheritance:"]
        if hasattr(obj, "_fields") or dataclasses.is_dataclass(obj):
            lines += ["   :exclude-members: " + ", ".join(_field_names(obj))]
    return [*lines, ""]


def _field_names(cls) -> list[str]:
    """A NamedTuple's or dataclass's fields, documented in its Attributes: section."""
    if hasattr(cls, "_fields"):
        names = list(cls._fields)
    else:
        names = [f.name for f in dataclasses.fields(cls)]
    return names + ["count", "index"] if hasattr(cls, "_fields") else names


def _short_repr(obj) -> str:
    if isinstance(obj, (int, float, str, bool)) or obj is None:
        text = repr(obj)
    elif isinstance(obj, tuple) and all(isinstance(x, (int, float, str, bool)) for x in obj):
        text = repr(obj)
    else:
        return ""
    return text if len(text) <= 80 else ""


def _summary(package: str, name: str, obj) -> str:
    """The first paragraph of a name's docstring, on one line."""
    if _kind(obj) == "data":
        doc, _ = _data_doc(package, name, obj)
    elif _kind(obj) == "module":
        doc = obj.__doc__
    else:
        doc = inspect.getdoc(obj)
    paragraph = []
    for line in inspect.cleandoc(doc or "").splitlines():
        if not line.strip():
            break
        paragraph.append(line.strip())
    return " ".join(paragraph) or "(no docstring)"


def _page(package: str) -> str:
    """The docname of a package's reference page."""
    return "/api/" + (package.split(".", 1)[1] if "." in package else "dgpirl_ppl")


class PublicAPI(SphinxDirective):
    """``.. public-api:: PACKAGE``: the reference of one public package."""

    required_arguments = 1
    has_content = False

    def run(self) -> list[nodes.Node]:
        package = self.arguments[0]
        names = _exports(package)
        location = self.get_location()
        lines = [
            f".. automodule:: {package}",
            "   :no-members:",
            "",
            ".. list-table::",
            "   :class: public-api-summary",
            "   :widths: 30 70",
            "",
        ]
        entries = []
        for name in names:
            where = home(package, name)
            indexed = where == package
            obj = getattr(_package(package), name)
            target = obj.__name__ if _kind(obj) == "module" else f"{where}.{name}"
            role = "mod" if _kind(obj) == "module" else "obj"
            lines += [f"   * - :py:{role}:`~{target}`", f"     - {_summary(package, name, obj)}"]
            for problem in problems(package, name) if indexed else ():
                logger.warning(
                    "%s.%s (%s): %s", package, name, _source(obj, package, name), problem,
                    location=location, type="public_api", subtype="docstring",
                )  # fmt: skip
            self._depend_on(obj)
            if not indexed:
                # the home's entry again, unindexed, so its references resolve as there
                entries += [
                    f".. rubric:: {package}.{name}",
                    "",
                    f"``{package}.{name}`` is :py:obj:`{where}.{name}`, documented there"
                    " and again here:",
                    "",
                ]
            entries += _entry(where, name, indexed)
        lines += ["", ".. rubric:: Reference", ""] + entries
        self.env.app.env.__dict__.setdefault("public_api_packages", {})[package] = self.env.docname
        node = nodes.section()
        node.document = self.state.document
        nested_parse_with_titles(self.state, StringList(lines, source=location), node)
        return node.children

    def _depend_on(self, obj) -> None:
        """Reread this page when the file defining ``obj`` changes (incremental builds)."""
        try:
            path = inspect.getsourcefile(inspect.unwrap(obj))
        except (TypeError, ValueError):
            return
        if path:
            self.env.note_dependency(path)


def _check_all_rendered(app, env) -> None:
    rendered = getattr(env, "public_api_packages", {})
    for package in REQUIRED:
        if package not in rendered:
            logger.warning(
                "no page renders the API of %s (.. public-api:: %s)",
                package,
                package,
                type="public_api",
                subtype="missing",
            )


def _purge(app, env, docname) -> None:
    rendered = getattr(env, "public_api_packages", {})
    for package in [p for p, d in rendered.items() if d == docname]:
        del rendered[package]


def _merge(app, env, docnames, other) -> None:
    env.__dict__.setdefault("public_api_packages", {}).update(
        getattr(other, "public_api_packages", {})
    )


# -- references: a name in a docstring, resolved through the object it names ----
#
# Docstrings name objects as their module sees them: ``:func:`warm_starts``` in
# a module of ``dgpirl_ppl.mdp``, ``:class:`~dgpirl_ppl.inference.engine.fit.FitResult```
# by its defining module's path. The reference pages index each object once, at
# its public package. A reference Sphinx cannot resolve is looked up as Python
# would from the docstring's own module (then from the documented class, the
# package, and as an absolute path); if that finds an object with a public
# entry, the reference goes to the entry; if it finds an object without one (a
# private helper or constant), it is rendered as code, without a link; if it
# finds nothing, the reference stays unresolved, a warning.


def _static(parent, name):
    if inspect.isclass(parent):
        for klass in parent.__mro__:
            if name in klass.__dict__:
                return klass.__dict__[name]
        fields = getattr(parent, "__dataclass_fields__", {})
        if name in fields:
            return fields[name]
        raise AttributeError(name)
    return getattr(parent, name)


def _lookup(path: str):
    """The object at a dotted path (module, then attributes), or _MISSING."""
    parts = path.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except Exception:
            continue
        try:
            for part in parts[i:]:
                obj = _static(obj, part)
        except AttributeError:
            return _MISSING
        return obj
    return _MISSING


_PUBLIC: dict[int, tuple[str, object]] = {}


def _public_names() -> dict[int, tuple[str, object]]:
    """id(object) -> (its documented name, the object) for every entry of the reference."""
    if _PUBLIC:
        return _PUBLIC
    for package in reversed(PACKAGES):  # the home (most specific) wins
        mod = _package(package)
        for name in getattr(mod, "__all__", ()):
            obj = getattr(mod, name)
            if _kind(obj) == "module":
                _PUBLIC[id(obj)] = (obj.__name__, obj)
                continue
            if not _is_api_object(obj):
                continue
            where = home(package, name)
            _PUBLIC[id(obj)] = (f"{where}.{name}", obj)
            if inspect.isclass(obj):
                for member in dir(obj):
                    if member.startswith("_"):
                        continue
                    try:
                        value = _static(obj, member)
                    except AttributeError:
                        continue
                    if id(value) not in _PUBLIC and (
                        callable(value) or isinstance(value, (property, classmethod, staticmethod))
                    ):
                        _PUBLIC[id(value)] = (f"{where}.{name}.{member}", value)
    for package in PACKAGES:
        mod = _package(package)
        _PUBLIC.setdefault(id(mod), (package, mod))
    return _PUBLIC


def _documented(node) -> object:
    """The object whose entry holds ``node`` (None outside an entry)."""
    from sphinx import addnodes

    parent = node.parent
    while parent is not None:
        if isinstance(parent, addnodes.desc_content):
            sig = parent.parent.children[0] if parent.parent is not None else None
            if isinstance(sig, addnodes.desc_signature) and sig.get("module") is not None:
                obj = _lookup(f"{sig['module']}.{sig['fullname']}")
                if obj is not _MISSING:
                    return obj
        parent = parent.parent
    return None


def _home_module(obj) -> str | None:
    target = obj.fget if isinstance(obj, property) else obj
    target = getattr(target, "__func__", target)
    try:
        target = inspect.unwrap(target)
    except ValueError:
        pass
    module = inspect.getmodule(target)
    return module.__name__ if module is not None else None


def _owner(obj, module: str | None) -> str | None:
    """The dotted path of the class holding a method or property (None for a function)."""
    target = obj.fget if isinstance(obj, property) else getattr(obj, "__func__", obj)
    qualname = getattr(target, "__qualname__", "")
    if module and "." in qualname:
        return f"{module}.{qualname.rsplit('.', 1)[0]}"
    return None


def _resolve_by_object(app, env, node, contnode):
    if node.get("refdomain") != "py":
        return None
    target = node["reftarget"].lstrip(".~")
    scopes = [""]
    documented = _documented(node)
    if documented is not None:
        module = _home_module(documented)
        if inspect.isclass(documented):
            scopes.insert(0, f"{documented.__module__}.{documented.__qualname__}.")
        else:
            owner = _owner(documented, module)
            if owner:
                scopes.insert(0, owner + ".")
        if module:
            scopes.insert(len(scopes) - 1, module + ".")
    if node.get("py:module"):
        prefix = node["py:module"] + "."
        if node.get("py:class"):
            scopes.insert(len(scopes) - 1, prefix + node["py:class"] + ".")
        scopes.insert(len(scopes) - 1, prefix)
    for scope in scopes:
        obj = _lookup(scope + target)
        if obj is _MISSING:
            continue
        public = _public_names().get(id(obj))
        if public is not None:
            domain = env.get_domain("py")
            role = "mod" if inspect.ismodule(obj) else "obj"
            node2 = node.deepcopy()
            node2["reftarget"] = public[0]
            node2["refspecific"] = False
            resolved = domain.resolve_xref(
                env, node["refdoc"], app.builder, role, public[0], node2, contnode
            )
            if resolved is not None:
                return resolved
        # a real object without an entry of its own: its name, as code
        return contnode
    return None


#: Members every pytree class has, which are JAX's plumbing rather than API.
_PLUMBING = frozenset({"tree_flatten", "tree_unflatten"})


def _skip_member(app, what, name, obj, skip, options):
    return True if name in _PLUMBING else None


def setup(app):
    app.add_directive("public-api", PublicAPI)
    app.connect("autodoc-skip-member", _skip_member)
    app.connect("env-check-consistency", _check_all_rendered)
    app.connect("env-purge-doc", _purge)
    app.connect("env-merge-info", _merge)
    app.connect("missing-reference", _resolve_by_object)
    return {"version": "1", "parallel_read_safe": True, "parallel_write_safe": True}
