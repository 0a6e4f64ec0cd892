"""What inference code may know of a model's sites: read from the program, or declared.

A reward model is an ordinary NumPyro program; the inference code needs to
know a few facts about it -- which sites form a deep-GP latent layer, which is
the reward GP's inducing outputs, the name of the plate over states, whether
the program can run without an MDP. A program built from the blocks
(:func:`~dgpirl_ppl.models.latent_layer`, :func:`~dgpirl_ppl.models.reward_gp`,
:func:`~dgpirl_ppl.models.observe_demonstrations`) says them itself: each
block marks its sites, and :func:`structure_of` reads the marks off a trace
(:func:`structure_from_trace`). A model may instead declare them, as a
:class:`Structure` (or a function of the model's options returning one) in
its ``structure`` attribute -- for layers written by hand; a declaration wins.
:class:`~dgpirl_ppl.inference.PaperGuide`,
:class:`~dgpirl_ppl.inference.PaperBound`,
:func:`~dgpirl_ppl.inference.run_nuts`,
:func:`~dgpirl_ppl.inference.predict_reward` and
:func:`~dgpirl_ppl.inference.sample_posterior` ask it instead of parsing site
names. A program that declares nothing and has no marked sites gets
``Structure()``: no latent layers, the ``"states"`` plate, and an MDP needed
to run it.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from typing import Any

from numpyro.infer.reparam import LocScaleReparam
from numpyro.primitives import Messenger

__all__ = ["STATE_PLATE", "LatentLayer", "Structure", "structure_of", "structure_from_trace"]

#: The plate over states that every per-state site of the built-in models is in.
#: For state-action features (S, A, F) it is the plate over the S * A
#: state-action points the reward is defined on (its size S * A); the name
#: stays, since it names the role (the reward's points), which is what the
#: inference code reads (:attr:`Structure.state_plate`).
STATE_PLATE = "states"


@dataclasses.dataclass(frozen=True)
class LatentLayer:
    """The three sites of one deep-GP latent layer (the paper's eq. 5).

    Attributes:
        inducing: ``V`` (m, K): the inducing outputs, each row ``~ N(0, K_WW)``.
        conditional: ``B`` (S, m): ``N(A V^T, Sigma_B)`` given V, in the state plate
            (a :class:`~dgpirl_ppl.distributions.GPConditional`, which keeps A).
        latent: ``D`` (S, m): ``N(B, lambda^-1)``, a Gaussian noisy copy of B.
    """

    inducing: str
    conditional: str
    latent: str

    @classmethod
    def numbered(cls, l: int) -> LatentLayer:
        """Layer ``l`` (0-based) of the built-in stack: V, B, D, then V2, B2, D2, ..."""
        tag = "" if l == 0 else str(l + 1)
        return cls(f"V{tag}", f"B{tag}", f"D{tag}")


@dataclasses.dataclass(frozen=True)
class Structure:
    """A model's sites, by role.

    Attributes:
        layers: the deep-GP latent layers, first (on the features) to last; a
            model with layers is one the paper's variational family
            (:class:`~dgpirl_ppl.inference.PaperGuide`) reads.
        reward_inducing: the reward GP's inducing outputs (``"f"``, ``"u"``),
            or ``None`` when the reward is not a sparse GP.
        reward: the deterministic site of the (S,) reward ((S, A) for
            state-action features).
        state_plate: the plate over states; sites inside it are per-state
            (per state-action pair, S * A of them, for state-action features).
        predicts_without_mdp: the program runs with ``mdp=None`` (the reward
            alone, no demonstrations site).
        init_options: the model's options that only choose initial values of
            parameters that are frozen once fitted (the inducing states);
            applying a fitted model to new features drops them, since they
            may not fit the new world (``inducing`` indices beyond its states).
    """

    layers: tuple[LatentLayer, ...] = ()
    reward_inducing: str | None = None
    reward: str = "reward"
    state_plate: str = STATE_PLATE
    predicts_without_mdp: bool = False
    init_options: frozenset[str] = frozenset()

    @property
    def deep_gp(self) -> bool:
        """Whether the model has latent layers the paper's family applies to."""
        return bool(self.layers)

    @property
    def noisy_copies(self) -> dict[str, str]:
        """``{latent site: the conditional site it is a noisy copy of}`` (D -> B)."""
        return {layer.latent: layer.conditional for layer in self.layers}

    def noncentred(self) -> dict[str, LocScaleReparam]:
        """A ``numpyro.handlers.reparam`` config that non-centres B and D of every layer.

        Given V, B and D are Gaussian with a scale that depends on the kernel
        and lambda: a centred parameterisation is a funnel for NUTS.
        """
        return {
            name: LocScaleReparam(0)
            for layer in self.layers
            for name in (layer.conditional, layer.latent)
        }


def _declared(model: Any) -> Structure | Callable[..., Structure] | None:
    """``model.structure``, looking through NumPyro handlers and ``functools.partial``."""
    for _ in range(100):  # a bound, in case a wrapper wraps itself
        declared = getattr(model, "structure", None)
        if declared is not None:
            return declared
        if isinstance(model, Messenger) and model.fn is not None:
            model = model.fn  # e.g. handlers.scale(dgpirl, 0.5)
        elif isinstance(model, functools.partial):
            model = model.func
        else:
            return None
    return None


def declared_structure(model: Any, **options: Any) -> Structure | None:
    """The :class:`Structure` a model declares for these options (``None`` if none)."""
    declared = _declared(model)
    if declared is None:
        return None
    if isinstance(declared, Structure):
        return declared
    if not callable(declared):
        raise TypeError(
            f"{getattr(model, '__name__', model)!r}.structure must be a Structure or a "
            f"function returning one; got {type(declared).__name__}"
        )
    out = declared(**options)
    if not isinstance(out, Structure):
        raise TypeError(
            f"{getattr(model, '__name__', model)!r}.structure(...) returned "
            f"{type(out).__name__}, not a Structure"
        )
    return out


def structure_of(model: Any, *args: Any, params: dict | None = None, **options: Any) -> Structure:
    """A model's :class:`Structure`: its declaration, else what its blocks mark.

    ``model.structure`` may be a :class:`Structure` or a callable taking the
    model's keyword options (e.g. ``layers=(4, 2)``) and returning one; the
    options it does not name are ignored. A model wrapped in NumPyro handlers
    (``handlers.scale(model, ...)``, ``handlers.reparam``, ...) or in
    ``functools.partial`` declares what the wrapped model declares. A model
    that declares nothing is traced with its arguments ``*args`` (features,
    mdp, demos) once, at its starts (:func:`~dgpirl_ppl.models.starts_run`,
    which costs no GP algebra), and its blocks' marks are read
    (:func:`structure_from_trace`); without arguments it gets ``Structure()``.

    Args:
        model: the program.
        *args: its positional arguments, to read an undeclared program's marks.
        params: parameter values to run it with (a fit's; otherwise the
            parameters are created as a fit would create them).
        **options: its keyword options.

    Returns:
        The declared or marked :class:`Structure` (``Structure()`` for an
        undeclared program called without arguments).
    """
    declared = declared_structure(model, **options)
    if declared is not None:
        return declared
    if not args:
        return Structure()
    from .starts import starts_trace

    return structure_from_trace(starts_trace(model, args, options, params, values=False))


def structure_from_trace(tr: dict) -> Structure:
    """The :class:`Structure` the blocks marked on a trace's sites.

    Layers are the sites marked by :func:`~dgpirl_ppl.models.latent_layer` (in
    the order their V sites were sampled), the reward GP's inducing outputs
    and the reward's name those of :func:`~dgpirl_ppl.models.reward_gp`, the
    state plate that of the layers; a program whose demonstrations site is
    :func:`~dgpirl_ppl.models.observe_demonstrations`'s runs without an MDP.
    """
    from .starts import mark_of

    layers, plate, reward_inducing, reward, demos = [], None, None, None, False
    for site in tr.values():
        if site["type"] != "sample":
            continue
        mark = mark_of(site)
        role = mark.get("role")
        if role == "inducing":
            layers.append(mark["layer"])
            plate = plate or mark.get("plate")
        elif role == "reward_inducing" and reward_inducing is None:
            reward_inducing, reward = site["name"], mark.get("reward")
        elif role == "demonstrations":
            demos = True
    return Structure(
        layers=tuple(layers),
        reward_inducing=reward_inducing,
        reward=reward or "reward",
        state_plate=plate or STATE_PLATE,
        predicts_without_mdp=demos,
    )
