"""The result of a fit, and its exact save/load round trip (``.npz`` + JSON header).

A save is atomic (a temporary file in the same folder, then ``os.replace``)
and carries a SHA-256 checksum of its contents, which :meth:`FitResult.load`
checks: a truncated or altered file is refused, never half-read.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import zipfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ...mdp import Demonstrations, TabularMDP

__all__ = ["FitResult"]

# /2 added the checksum entry (required); /1 files, without one, still load.
_FORMAT = "dgpirl_ppl.FitResult/2"
_FORMATS = ("dgpirl_ppl.FitResult/1", _FORMAT)
_CHECKSUM = "__sha256__"


@dataclasses.dataclass(eq=False)
class FitResult:
    """The outcome of :func:`fit`.

    Attributes:
        params: ``{name: array}``, the best restart's parameters in constrained
            space (what ``svi.get_params`` gives and ``init_params`` takes): the
            last point of that restart at which the loss and its gradients were
            finite -- normally the optimiser's final iterate.
        losses: (R, steps) float array, the loss at each step of each restart
            (evaluated before that step's update); NaN where a step was
            rejected or not run (early stopping).
        final_losses: (R,) the loss at each restart's returned parameters.
        scores: (R,) the selection score: the mean of the finite losses over
            the last ``window`` steps and ``final_losses`` (smooths a
            stochastic loss). The best restart has the lowest score.
        best_restart: index of the restart whose parameters are ``params``.
        seconds: wall-clock seconds of the whole fit (compilation included).
        converged: whether the best restart met the convergence test.
        restart_converged: (R,) bool, the test for every restart.
        steps_run: (R,) int, optimisation steps run per restart.
        rejected: (R,) int, steps rejected as non-finite per restart.
        seed: the base seed; restart ``r`` used ``seed + r``.
        info: plain metadata (optimiser, loss, tol, window, ...).
        model, guide, model_args, model_kwargs: what was fitted, kept in memory
            for :func:`~dgpirl_ppl.inference.posteriors.posterior.sample_posterior`. They
            are not code that can be saved: :meth:`load` reattaches ``model`` and
            ``guide``; the arguments are saved when they are arrays,
            :class:`~dgpirl_ppl.mdp.Demonstrations`,
            :class:`~dgpirl_ppl.mdp.TabularMDP`, plain scalars/strings or
            lists, tuples and dicts of those (``info["args_saved"]`` says).

    The convergence test: the relative change between the mean loss over the
    last ``window`` steps and over the ``window`` steps before is below
    ``tol`` (``REPORT_TOL`` = 1e-4 when ``fit`` had ``tol=None``, which does
    not stop early), with no rejected step in the last window.
    """

    params: dict[str, np.ndarray]
    losses: np.ndarray
    final_losses: np.ndarray
    scores: np.ndarray
    best_restart: int
    seconds: float
    converged: bool
    restart_converged: np.ndarray
    steps_run: np.ndarray
    rejected: np.ndarray
    seed: int
    info: dict[str, Any] = dataclasses.field(default_factory=dict)
    model: Callable | None = None
    guide: Callable | None = None
    model_args: tuple | None = ()
    model_kwargs: dict[str, Any] | None = dataclasses.field(default_factory=dict)

    @property
    def loss(self) -> float:
        """The loss at :attr:`params` (the best restart's final loss)."""
        return float(self.final_losses[self.best_restart])

    @property
    def best_losses(self) -> np.ndarray:
        """(steps_run,) the best restart's loss trace."""
        return self.losses[self.best_restart, : int(self.steps_run[self.best_restart])]

    def __repr__(self) -> str:
        return (
            f"FitResult(loss={self.loss:.6g}, best_restart={self.best_restart}, "
            f"restarts={len(self.final_losses)}, steps_run={self.steps_run.tolist()}, "
            f"converged={self.converged}, rejected={self.rejected.tolist()}, "
            f"seconds={self.seconds:.2f})"
        )

    # -- persistence -----------------------------------------------------------
    def save(self, path: Any) -> None:
        """Write the result to ``path`` as one ``.npz`` file (arrays + a JSON header).

        Arrays are stored bit for bit, with a SHA-256 checksum over them and
        the header; ``model`` and ``guide`` are not stored. The write is atomic:
        the file goes to a temporary name in the same folder and is renamed
        onto ``path`` once complete, so a crash leaves the old file (or none),
        never a half-written one. ``path`` is used as given (no ``.npz`` added).
        """
        arrays: dict[str, np.ndarray] = {}
        for i, v in enumerate(self.params.values()):
            arrays[f"params/{i}"] = np.asarray(v)
        for k in ("losses", "final_losses", "scores", "restart_converged", "steps_run"):
            arrays[k] = np.asarray(getattr(self, k))
        arrays["rejected"] = np.asarray(self.rejected)
        args_spec = kwargs_spec = None
        try:
            extra: dict[str, np.ndarray] = {}
            args_spec = _encode(tuple(self.model_args or ()), "args", extra)
            kwargs_spec = _encode(dict(self.model_kwargs or {}), "kwargs", extra)
            arrays.update(extra)
        except TypeError:
            args_spec = kwargs_spec = None
        meta = {
            "format": _FORMAT,
            "param_names": list(self.params),
            "best_restart": int(self.best_restart),
            "seconds": float(self.seconds),
            "converged": bool(self.converged),
            "seed": int(self.seed),
            "info": {**self.info, "args_saved": args_spec is not None},
            "model_args": args_spec,
            "model_kwargs": kwargs_spec,
        }
        arrays["__meta__"] = np.array(json.dumps(meta))
        arrays[_CHECKSUM] = np.array(_checksum(arrays))
        _write_atomically(Path(path), arrays)

    @classmethod
    def load(
        cls,
        path: Any,
        model: Callable | None = None,
        guide: Callable | None = None,
        *,
        model_args: tuple | None = None,
        model_kwargs: dict[str, Any] | None = None,
    ) -> FitResult:
        """Read a result written by :meth:`save`.

        A file that is truncated, altered (its checksum does not match) or not
        a saved FitResult raises ``ValueError`` naming it. Files written before
        checksums were added (format ``FitResult/1``) load unchecked.

        Args:
            path: the file.
            model: the model, reattached (needed to sample the posterior).
            guide: the guide, reattached (needed to sample the posterior).
            model_args: the model's positional arguments, overriding the saved
                ones (needed when they could not be saved,
                ``info["args_saved"] == False``).
            model_kwargs: the model's keyword arguments, overriding the saved
                ones (likewise).
        """
        meta, arrays = _read(path)
        params = {n: arrays[f"params/{i}"] for i, n in enumerate(meta["param_names"])}
        if model_args is None:
            spec = meta["model_args"]
            model_args = _decode(spec, arrays) if spec is not None else None
        if model_kwargs is None:
            spec = meta["model_kwargs"]
            model_kwargs = _decode(spec, arrays) if spec is not None else None
        return cls(
            params=params,
            losses=arrays["losses"],
            final_losses=arrays["final_losses"],
            scores=arrays["scores"],
            best_restart=meta["best_restart"],
            seconds=meta["seconds"],
            converged=meta["converged"],
            restart_converged=arrays["restart_converged"],
            steps_run=arrays["steps_run"],
            rejected=arrays["rejected"],
            seed=meta["seed"],
            info=meta["info"],
            model=model,
            guide=guide,
            model_args=model_args,
            model_kwargs=model_kwargs,
        )


# -- the file: checksum, atomic write, checked read ----------------------------------
def _checksum(arrays: Mapping[str, np.ndarray]) -> str:
    """SHA-256 (hex) over every entry but the checksum, in name order.

    Each entry contributes its name, dtype, shape and raw bytes (the JSON
    header is the ``__meta__`` entry), so the digest is the same for the arrays
    written and the arrays read back.
    """
    h = hashlib.sha256()
    for name in sorted(k for k in arrays if k != _CHECKSUM):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}\0{a.dtype.str}\0{a.shape}\0{a.nbytes}\0".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _write_atomically(path: Path, arrays: Mapping[str, np.ndarray]) -> None:
    """``np.savez`` to a temporary file beside ``path``, fsync, then ``os.replace`` it."""
    folder = path.parent
    for _ in range(100):
        tmp = folder / f".{path.name}.{os.urandom(4).hex()}.tmp"
        try:
            # O_EXCL: never reuse a name; mode 0o666 minus the umask, as a plain open.
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
            break
        except FileExistsError:
            continue
    else:  # pragma: no cover - 100 collisions of a 32-bit random name
        raise OSError(f"path: could not create a temporary file in {folder}")
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **arrays)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    try:  # make the rename itself durable (POSIX; not possible on every system)
        dir_fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(dir_fd)
    except OSError:
        pass
    finally:
        os.close(dir_fd)


_ARRAYS = ("losses", "final_losses", "scores", "restart_converged", "steps_run", "rejected")
_HEADER = (
    "param_names",
    "best_restart",
    "seconds",
    "converged",
    "seed",
    "info",
    "model_args",
    "model_kwargs",
)
# What a truncated or damaged .npz raises inside numpy and zipfile (RuntimeError:
# a flipped flag bit reads as "encrypted" or "unsupported compression").
_DAMAGED = (EOFError, ValueError, zipfile.BadZipFile, OSError, RuntimeError)


def _read(path: Any) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """The header and arrays of a saved FitResult; ``ValueError`` if damaged or altered."""
    try:
        data = np.load(path, allow_pickle=False)
    except (FileNotFoundError, PermissionError, IsADirectoryError):
        raise  # no file to judge
    except _DAMAGED as err:
        raise ValueError(f"path: {path} is truncated or damaged ({err})") from err
    if not isinstance(data, np.lib.npyio.NpzFile):
        raise ValueError(f"path: {path} is not a saved FitResult (a single .npy array)")
    try:
        with data:
            arrays = {k: data[k] for k in data.files}
    except _DAMAGED as err:
        raise ValueError(f"path: {path} is truncated or damaged ({err})") from err
    try:
        meta = json.loads(str(arrays["__meta__"]))
    except (KeyError, ValueError) as err:
        raise ValueError(f"path: {path} is not a saved FitResult (no readable header)") from err
    if not isinstance(meta, dict) or meta.get("format") not in _FORMATS:
        raise ValueError(f"path: {path} is not a saved FitResult")
    stored = arrays.pop(_CHECKSUM, None)
    if stored is None and meta["format"] != _FORMATS[0]:
        raise ValueError(f"path: {path} has lost its checksum: it was altered or damaged")
    if stored is not None and str(stored) != _checksum(arrays):
        raise ValueError(f"path: {path} fails its checksum: it was altered or damaged")
    missing = [k for k in _HEADER if k not in meta]
    missing += [k for k in _ARRAYS if k not in arrays]
    names = meta.get("param_names", [])
    missing += [f"params/{i}" for i in range(len(names)) if f"params/{i}" not in arrays]
    if missing:
        raise ValueError(f"path: {path} is not a complete saved FitResult (no {missing})")
    return meta, arrays


# -- saving model arguments ------------------------------------------------------
_SCALARS = (type(None), bool, int, float, str)


def _encode(value: Any, key: str, arrays: dict[str, np.ndarray]) -> dict[str, Any]:
    """A JSON spec of ``value``, its arrays put in ``arrays``; TypeError if unsupported."""
    if isinstance(value, _SCALARS):
        return {"kind": "scalar", "value": value}
    if isinstance(value, np.generic):
        return {"kind": "scalar", "value": value.item()}
    if isinstance(value, np.ndarray | jax.Array):
        arrays[key] = np.asarray(value)
        return {"kind": "array", "key": key}
    if isinstance(value, Demonstrations):
        for f in ("states", "actions", "lengths"):
            arrays[f"{key}/{f}"] = np.asarray(getattr(value, f))
        return {"kind": "demonstrations", "key": key}
    if isinstance(value, TabularMDP):
        arrays[f"{key}/successors"] = np.asarray(value.successors)
        arrays[f"{key}/probs"] = np.asarray(value.probs)
        return {"kind": "mdp", "key": key, "discount": value.discount}
    if isinstance(value, tuple | list):
        items = [_encode(v, f"{key}/{i}", arrays) for i, v in enumerate(value)]
        return {"kind": type(value).__name__, "items": items}
    if isinstance(value, Mapping) and all(isinstance(k, str) for k in value):
        return {
            "kind": "dict",
            "items": {k: _encode(v, f"{key}/{k}", arrays) for k, v in value.items()},
        }
    raise TypeError(f"cannot save a model argument of type {type(value).__name__}")


def _decode(spec: dict[str, Any], arrays: Mapping[str, np.ndarray]) -> Any:
    kind, key = spec["kind"], spec.get("key")
    if kind == "scalar":
        return spec["value"]
    if kind == "array":
        return arrays[key]
    if kind == "demonstrations":
        obj = object.__new__(Demonstrations)  # stored arrays are already validated
        obj.states, obj.actions, obj.lengths = (
            jnp.asarray(arrays[f"{key}/{f}"]) for f in ("states", "actions", "lengths")
        )
        return obj
    if kind == "mdp":
        return TabularMDP(arrays[f"{key}/successors"], arrays[f"{key}/probs"], spec["discount"])
    if kind in ("tuple", "list"):
        items = [_decode(s, arrays) for s in spec["items"]]
        return tuple(items) if kind == "tuple" else items
    if kind == "dict":
        return {k: _decode(s, arrays) for k, s in spec["items"].items()}
    raise ValueError(f"unknown saved argument kind {kind!r}")
