"""Optimiser adapters: optax and NumPyro optimisers behind one interface for ``fit``.

Each adapter has ``init(params)``, ``params(state)``, ``step(f, state, scale,
has_aux=False)`` (value, grads or None, the state after an update scaled by
``scale``, and f's auxiliary output when ``f`` returns ``(value, aux)``),
``moved(state, params)`` (the state carried to other parameters, for
backtracking), ``after_bad_update(state)`` (the state to retry from after an
update that made the parameters non-finite) and ``linesearch`` (whether the
optimiser's state stores the value and gradient its line search found, as
``optax.lbfgs()`` does). :func:`_adapter` picks the adapter for an optimiser
(``optax.adam(1e-2)`` for ``None``); :func:`_describe` names an optimiser for the
``info`` of a :class:`~dgpirl_ppl.inference.engine.result.FitResult`.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import optax
from jax import lax

from ..._compat import is_numpyro_optimizer


def _scaled(updates, scale):
    # scale is a power of two, so ``u * 1`` is exactly ``u`` and an unscaled
    # step is bit-identical to the optimiser's own.
    return jax.tree.map(lambda u: u * scale.astype(u.dtype), updates)


class _Optax:
    """optax transformation; state ``(params, opt_state)`` over unconstrained params."""

    def __init__(self, tx: optax.GradientTransformation):
        self.tx = optax.with_extra_args_support(tx)
        self.linesearch = False

    def init(self, params):
        opt_state = self.tx.init(params)
        try:  # L-BFGS and other line searches store the value and grad they found
            self.linesearch = (
                optax.tree.get(opt_state, "value") is not None
                and optax.tree.get(opt_state, "grad") is not None
            )
        except KeyError:
            self.linesearch = False
        return params, opt_state

    @staticmethod
    def params(state):
        return state[0]

    def _forget_value(self, opt_state, pred=True):
        """A line search's stored value and grad belong to the point it chose; when
        the parameters end elsewhere, mark them stale (``inf``) so that
        ``value_and_grad_from_state`` evaluates them afresh."""
        if not self.linesearch:
            return opt_state
        value = optax.tree.get(opt_state, "value")
        stale = jnp.where(pred, jnp.full_like(value, jnp.inf), value)
        return optax.tree.set(opt_state, value=stale)

    def step(self, f, state, scale, has_aux=False):
        params, opt_state = state
        aux = None
        if self.linesearch:
            if has_aux:  # the line search evaluates f again, inside its own loop
                raise ValueError("a line-search optimiser takes no auxiliary outputs")
            value, grads = optax.value_and_grad_from_state(f)(params, state=opt_state)
        elif has_aux:
            (value, aux), grads = jax.value_and_grad(f, has_aux=True)(params)
        else:
            value, grads = jax.value_and_grad(f)(params)
        updates, opt_state = self.tx.update(
            grads, opt_state, params, value=value, grad=grads, value_fn=f
        )
        new = optax.apply_updates(params, _scaled(updates, scale))
        return value, grads, (new, self._forget_value(opt_state, scale != 1)), aux

    def moved(self, state, params):
        return params, self._forget_value(state[1])

    def after_bad_update(self, state):
        # A line-search method's bad update comes from its curvature memory
        # (the line search itself only shortens the step): restart it, as
        # L-BFGS implementations do after a failed step. Other methods retry
        # the same update at a smaller scale.
        if self.linesearch:
            return state[0], self.tx.init(state[0])
        return state


class _NumPyro:
    """A NumPyro optimiser (``numpyro.optim.Adam`` ..., ``Minimize``).

    Its parameters live inside its state, so a scaled or backtracked step
    re-initialises the state at the new parameters (keeping the step count).
    """

    linesearch = False

    def __init__(self, optim: Any):
        self.optim = optim

    def init(self, params):
        return self.optim.init(params)

    def params(self, state):
        return self.optim.get_params(state)

    def moved(self, state, params):
        return state[0], self.optim.init(params)[1]

    def step(self, f, state, scale, has_aux=False):
        (value, aux), new = self.optim.eval_and_update(
            f if has_aux else lambda p: (f(p), None), state
        )
        old_p, new_p = self.params(state), self.params(new)
        shrunk = jax.tree.map(lambda a, b: a + scale.astype(a.dtype) * (b - a), old_p, new_p)
        new = lax.cond(scale == 1, lambda: new, lambda: self.moved(new, shrunk))
        return value, None, new, aux

    @staticmethod
    def after_bad_update(state):
        return state


def _adapter(optimizer):
    if optimizer is None:
        return _Optax(optax.adam(1e-2))
    if isinstance(optimizer, optax.GradientTransformation):
        return _Optax(optimizer)
    if is_numpyro_optimizer(optimizer):
        return _NumPyro(optimizer)
    raise TypeError(
        "optimizer must be an optax GradientTransformation or a numpyro.optim optimiser; "
        f"got {type(optimizer).__name__}"
    )


def _describe(obj: Any) -> str:
    if isinstance(obj, optax.GradientTransformation):
        return "optax transformation"
    return type(obj).__name__
