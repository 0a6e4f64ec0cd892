"""Shared pieces of the non-probabilistic baselines (MMP, MWAL, LEARCH).

The statistics follow Levine's IRL toolkit (the code published with GPIRL):

- the expert's discounted visitation ``mu_E(s, a) = (1/N) sum_i sum_t
  discount^t [s_it = s, a_it = a]`` over the valid demonstrated steps (the
  toolkit's ``muE``; its total mass is ``sum_t discount^t`` over the
  demonstrated horizon, not ``1 / (1 - discount)``);
- the learner's discounted occupancy of its greedy plan from a start
  distribution, uniform by default (the toolkit's ``standardmdpfrequency``);
- the toolkit's structured loss ``L(s, a)``: over the demonstrated visits of
  ``s``, the fraction in which the expert took an action other than ``a``
  (0 at states the expert never visited).

The toolkit compares ``mu_E`` (mass about 5.7 for 8 steps at discount 0.9)
with the learner's occupancy (mass 10) as they are; :data:`VISITATIONS` names
that comparison ``"toolkit"`` and offers two that remove the mismatch.

Everything here is NumPy on the host except the planners, which are the jitted
ones from :mod:`dgpirl_ppl.mdp`; a baseline's loop calls them with arrays of
one shape and dtype, so each compiles once.

State-action features: every baseline's reward is linear in the features,
``r = phi w (+ b)``; with state features ``phi(s)`` (S, F) the feature
expectations of a visitation are ``sum_s D(s) phi(s)``, with state-action
features ``phi(s, a)`` (S, A, F) (a state-action reward (S, A)) they are
``sum_{s,a} D(s, a) phi(s, a)`` over the *state-action* visitation: the
expert's ``mu_E(s, a)`` as counted, the learner's ``D(s) pi(a|s)`` (its plan
is stationary, so this holds for every :data:`VISITATIONS`);
:class:`VisitationMatch` gives both sides at either level
(``state_action=True``) and :func:`feature_expectations` contracts them with
the features.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import jax.numpy as jnp
import numpy as np

from dgpirl_ppl.mdp import Demonstrations, TabularMDP, occupancy, value_iteration
from dgpirl_ppl.mdp.checks import real_values

__all__ = [
    "COST_SCALE",
    "LINKS",
    "VISITATIONS",
    "LinearRewardModel",
    "MatchedVisitation",
    "VisitationMatch",
    "check_inputs",
    "check_positive_int",
    "empirical_start",
    "expert_loss",
    "expert_visitation",
    "feature_expectations",
    "greedy_plan",
    "link_reward",
    "policy_occupancy",
    "resolve_start",
]

#: Output links of :class:`LinearRewardModel`: ``"identity"`` gives
#: ``r = X w + b``; ``"neg_exp"`` gives LEARCH's cost-based reward
#: ``r = -COST_SCALE * exp(z - max z)`` with ``z = X w + b``.
LINKS = ("identity", "neg_exp")

#: How the expert's and the learner's visitations are compared:
#:
#: - ``"toolkit"``: as published, the expert's discounted counts over the
#:   demonstrated horizon (mass ``sum_t discount^t``) against the learner's
#:   occupancy over the infinite horizon from ``start`` (mass ``1/(1-discount)``);
#: - ``"normalized"``: the same, with the expert's counts rescaled to the
#:   learner's mass ``1/(1-discount)`` (its empirical discounted state
#:   distribution), which removes the mass mismatch of the toolkit's comparison;
#: - ``"matched"``: the learner's visitation over each demonstration's own
#:   horizon from its own start state, the statistic the expert's counts are
#:   (:class:`MatchedVisitation`; not for MMP, whose margin is a value from
#:   ``start``).
VISITATIONS = ("toolkit", "normalized", "matched")

#: LEARCH's normalisation: the largest cost of a world is 10 (the toolkit's
#: ``-exp(s - max(s) + log(10))``).
COST_SCALE = 10.0


@dataclass(frozen=True, eq=False)
class LinearRewardModel:
    """A reward linear in the state features (or state-action features), learned by a baseline.

    Attributes:
        weights: (F,) weights over the feature columns (as given, unscaled).
        bias: the constant term ``b``.
        reward: (S,) the reward on the training states, ``predict(features)``;
            (S, A) for state-action features.
        iterations: iterations (planner calls in the main loop) used.
        info: method-specific diagnostics (objective, gaps, paths, settings).
        link: ``"identity"`` (``r = X w + b``) or ``"neg_exp"`` (LEARCH:
            ``r = -10 exp(z - max z)``, ``z = X w + b``, normalised per world
            as the toolkit's ``learchtransfer`` does).
        method: the baseline's name.
        num_actions: A when the reward was learned on (S, A, F) state-action
            features (``predict`` then takes (S', A, F) and gives (S', A));
            ``None`` for state features.
    """

    weights: np.ndarray
    bias: float
    reward: np.ndarray = field(repr=False)
    iterations: int
    info: dict = field(default_factory=dict, repr=False)
    link: str = "identity"
    method: str = ""
    num_actions: int | None = None

    def predict(self, features: Any) -> np.ndarray:
        """The reward on new states (transfer without demonstrations).

        Args:
            features: (S', F) array of the new states' features, the columns
                in the training order; (S', A, F) state-action features when
                the reward was learned on state-action features.

        Returns:
            (S',) float64 array; (S', A) for state-action features.
        """
        x = real_values(features, "features").astype(np.float64)  # real, finite
        F, A = self.weights.shape[0], self.num_actions
        if x.ndim in (2, 3) and x.shape[0] < 1:
            raise ValueError(f"features must have at least one row (a state); got {x.shape}")
        if A is None and (x.ndim != 2 or x.shape[1] != F):
            kind = " (state-action features; it was learned on state features)"
            raise ValueError(
                f"features must have shape (S', F) with F = {F}; got {x.shape}"
                + (kind if x.ndim == 3 else "")
            )
        if A is not None and (x.ndim != 3 or x.shape[1:] != (A, F)):
            raise ValueError(
                f"features must have shape (S', A, F) = (S', {A}, {F}), the state-action "
                f"features it was learned on; got {x.shape}"
            )
        return link_reward(x @ self.weights + self.bias, self.link)


def link_reward(z: np.ndarray, link: str) -> np.ndarray:
    """Apply a :data:`LINKS` output link to the linear scores ``z`` (S,) or (S, A)."""
    if link == "identity":
        return np.asarray(z, dtype=np.float64)
    if link == "neg_exp":
        return -COST_SCALE * np.exp(z - np.max(z))
    raise ValueError(f"link must be one of {LINKS}; got {link!r}")


# ---------------------------------------------------------------------------
# input checks


def check_positive_int(name: str, value: Any) -> int:
    """Return ``value`` as an int, or raise ``ValueError`` unless it is >= 1."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise ValueError(f"{name} must be a positive integer; got {value!r}")
    return int(value)


def check_inputs(features: Any, mdp: Any, demos: Any, seed: Any = 0) -> np.ndarray:
    """Validate a baseline's data eagerly; return the features as float64.

    Args:
        features: (S, F) real array, finite, one row per state of ``mdp``;
            or (S, A, F) state-action features, one row per state-action pair.
        mdp: a :class:`~dgpirl_ppl.mdp.TabularMDP`.
        demos: :class:`~dgpirl_ppl.mdp.Demonstrations` of ``mdp`` with at
            least one valid step.
        seed: an integer.

    Returns:
        (S, F) or (S, A, F) float64 NumPy array.

    Raises:
        TypeError: ``mdp`` or ``demos`` of the wrong type.
        ValueError: a shape, value or index is wrong (the message names it).
    """
    if not isinstance(mdp, TabularMDP):
        raise TypeError(f"mdp must be a TabularMDP; got {type(mdp).__name__}")
    if not isinstance(demos, Demonstrations):
        raise TypeError(f"demos must be Demonstrations; got {type(demos).__name__}")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
        raise ValueError(f"seed must be an integer; got {seed!r}")
    x = real_values(features, "features")  # real and finite
    S, A = mdp.num_states, mdp.num_actions
    if x.ndim == 3:
        if x.shape[0] != S or x.shape[1] != A or x.shape[2] < 1:
            raise ValueError(
                f"features must have shape (S, F) with S = mdp.num_states = {S} and F >= 1, or "
                f"(S, A, F) with A = mdp.num_actions = {A} (state-action features); got {x.shape}"
            )
    elif x.ndim != 2 or x.shape[0] != S or x.shape[1] < 1:
        raise ValueError(
            f"features must have shape (S, F) with S = mdp.num_states = {S} and F >= 1 "
            f"(or (S, A, F) state-action features); got {x.shape}"
        )
    x = x.astype(np.float64)
    demos.validate(mdp, "demos")
    if int(np.asarray(demos.lengths).sum()) == 0:
        raise ValueError("demos hold no valid steps")
    return x


# ---------------------------------------------------------------------------
# expert statistics


def expert_visitation(demos: Demonstrations, num_states: int, num_actions: int, discount: float):
    """The expert's discounted state-action visitation, the toolkit's ``muE``.

    .. math::

        \\mu_E(s, a) = \\frac{1}{N} \\sum_i \\sum_{t < T_i} \\gamma^t
        [s_{it} = s, a_{it} = a]

    Args:
        demos: N trajectories (padding ignored).
        num_states: S.
        num_actions: A.
        discount: gamma.

    Returns:
        (S, A) float64 array; sum over actions for the state visitation.
    """
    states, actions = np.asarray(demos.states), np.asarray(demos.actions)
    mask = np.asarray(demos.mask)
    N, T = states.shape
    w = np.where(mask, discount ** np.arange(T)[None, :], 0.0) / N
    mu = np.zeros(num_states * num_actions)
    np.add.at(mu, (states * num_actions + actions).reshape(-1), w.reshape(-1))
    return mu.reshape(num_states, num_actions)


def expert_loss(demos: Demonstrations, num_states: int, num_actions: int) -> np.ndarray:
    """The toolkit's structured loss: how often the expert disagreed with ``a`` at ``s``.

    ``L(s, a) = 1 - n(s, a) / n(s)`` at demonstrated states (``n`` the
    undiscounted visit counts), 0 at states never demonstrated. This is the
    running average of ``[a != a_t]`` over the visits that the toolkit's MMP
    and LEARCH compute.

    Returns:
        (S, A) float64 array in [0, 1].
    """
    states, actions = np.asarray(demos.states), np.asarray(demos.actions)
    mask = np.asarray(demos.mask)
    counts = np.zeros((num_states, num_actions))
    np.add.at(counts, (states[mask], actions[mask]), 1.0)
    n = counts.sum(axis=1, keepdims=True)
    return np.where(n > 0, 1.0 - counts / np.maximum(n, 1.0), 0.0)


def feature_expectations(features: np.ndarray, visitation: np.ndarray) -> np.ndarray:
    """(F,) the features' expectation under a visitation.

    ``features.T @ visitation`` for (S, F) state features and an (S,) state
    visitation; ``sum_{s,a} visitation(s, a) features(s, a)`` for (S, A, F)
    state-action features and an (S, A) state-action visitation.
    """
    if features.ndim == 2:
        return features.T @ visitation
    return np.einsum("saf,sa->f", features, visitation)


def empirical_start(demos: Demonstrations, num_states: int) -> np.ndarray:
    """(S,) the distribution of the demonstrations' first states (non-empty ones)."""
    lengths = np.asarray(demos.lengths)
    first = np.asarray(demos.states)[lengths > 0, 0]
    d0 = np.bincount(first, minlength=num_states).astype(np.float64)
    return d0 / d0.sum()


def resolve_start(start: Any, demos: Demonstrations, num_states: int) -> np.ndarray:
    """The learner's start distribution: uniform (the toolkit), empirical, or given.

    Args:
        start: ``None`` or ``"uniform"`` (the toolkit's choice), ``"empirical"``
            (:func:`empirical_start`), or an (S,) probability array.
        demos: the demonstrations (for ``"empirical"``).
        num_states: S.

    Returns:
        (S,) float64 array summing to one.
    """
    if start is None or (isinstance(start, str) and start == "uniform"):
        return np.full(num_states, 1.0 / num_states)
    if isinstance(start, str):
        if start == "empirical":
            return empirical_start(demos, num_states)
        raise ValueError(
            f"start must be None, 'uniform', 'empirical' or an (S,) array; got {start!r}"
        )
    d0 = np.asarray(start, dtype=np.float64)
    if d0.shape != (num_states,):
        raise ValueError(f"start must have shape (S,) = ({num_states},); got {d0.shape}")
    if not np.all(np.isfinite(d0)) or d0.min() < 0 or abs(d0.sum() - 1.0) > 1e-6:
        raise ValueError("start must be a probability distribution over states")
    return d0


# ---------------------------------------------------------------------------
# the learner's side


def planner_dtype():
    """The float dtype the planners run in (float64 when x64 is on)."""
    return jnp.result_type(float)


def greedy_plan(mdp: TabularMDP, reward_sa: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Greedy value iteration on ``reward_sa`` (S, A).

    Returns:
        ``(value, policy)``: (S,) optimal values and the (S, A) one-hot greedy
        policy (first action on ties), float64 NumPy.
    """
    sol = value_iteration(mdp, jnp.asarray(reward_sa, planner_dtype()))
    return np.asarray(sol.v, dtype=np.float64), np.asarray(sol.policy, dtype=np.float64)


def policy_occupancy(mdp: TabularMDP, policy: np.ndarray, start: np.ndarray) -> np.ndarray:
    """(S,) discounted occupancy of ``policy`` (S, A) from ``start`` (S,), float64."""
    dtype = planner_dtype()
    d = occupancy(mdp, jnp.asarray(policy, dtype), jnp.asarray(start, dtype))
    return np.asarray(d, dtype=np.float64)


class VisitationMatch:
    """The expert's state visitation and the learner's side, compared per :data:`VISITATIONS`.

    Args:
        mdp: the MDP.
        demos: the expert's demonstrations.
        visitation: one of :data:`VISITATIONS`.
        start: the learner's start for ``"toolkit"`` and ``"normalized"``
            (:func:`resolve_start`; ``None``: ``mdp.start``, else uniform); must
            be ``None`` for ``"matched"``, which starts where the demonstrations start.
        state_action: compare state-action visitations (S, A) instead (for
            state-action features): the expert's ``mu_E(s, a)``, the
            learner's ``D(s) pi(a|s)``.

    Attributes:
        expert: (S,) the expert's state visitation ``mu_E``; (S, A) its
            state-action visitation with ``state_action``.
        start: (S,) the learner's start distribution (the demonstrations'
            empirical one for ``"matched"``).
    """

    def __init__(
        self,
        mdp: TabularMDP,
        demos: Demonstrations,
        visitation: Any,
        start: Any = None,
        *,
        state_action: bool = False,
    ):
        if not isinstance(visitation, str) or visitation not in VISITATIONS:
            raise ValueError(f"visitation must be one of {VISITATIONS}; got {visitation!r}")
        S, A = mdp.num_states, mdp.num_actions
        self.mdp, self.visitation = mdp, visitation
        self.state_action = bool(state_action)
        mu = expert_visitation(demos, S, A, mdp.discount)
        if not self.state_action:
            mu = mu.sum(axis=1)
        if visitation == "normalized":
            mu = mu / (mu.sum() * (1.0 - mdp.discount))
        self.expert = mu
        if visitation == "matched":
            if start is not None:
                raise ValueError("start must be None with visitation='matched'")
            self._matched = MatchedVisitation(mdp, demos)
            self.start = empirical_start(demos, S)
        else:  # None: the MDP's own start distribution where it has one (the toolkit's: uniform)
            self.start = resolve_start(mdp.start if start is None else start, demos, S)

    def plan(self, reward_sa: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Greedy plan on ``reward_sa`` (S, A) and the learner's visitation.

        Returns:
            ``(value, policy, visitation)``: (S,) optimal values, (S, A) one-hot
            greedy policy and (S,) the learner's visitation, comparable with
            :attr:`expert` ((S, A) with ``state_action``).
        """
        value, policy = greedy_plan(self.mdp, reward_sa)
        return value, policy, self.of_policy(policy)

    def of_policy(self, policy: np.ndarray) -> np.ndarray:
        """The learner's visitation under ``policy`` (S, A), comparable with :attr:`expert`."""
        if self.visitation == "matched":
            d = self._matched(policy)
        else:
            d = policy_occupancy(self.mdp, policy, self.start)
        return d[:, None] * policy if self.state_action else d


class MatchedVisitation:
    """The learner's discounted visitation over the demonstrations' own horizons and starts.

    For a policy ``pi`` this is ``(1/N) sum_i sum_{t < T_i} discount^t
    Pr_pi(s_t = s | s_0 = s_i0)``: what :func:`expert_visitation` (summed over
    actions) would be in expectation had the demonstrator followed ``pi`` from
    the same start states for the same lengths. Comparing it with ``mu_E``
    removes the horizon and start mismatch of the toolkit's comparison (``mu_E``
    over T steps against the learner's infinite-horizon occupancy).

    Args:
        mdp: the MDP.
        demos: the demonstrations (their start states and lengths are used).
    """

    def __init__(self, mdp: TabularMDP, demos: Demonstrations):
        S = mdp.num_states
        self._discount = mdp.discount
        self._succ = np.asarray(mdp.successors).reshape(-1)
        self._probs = np.asarray(mdp.probs, dtype=np.float64)
        lengths = np.asarray(demos.lengths)
        first = np.asarray(demos.states)[:, 0]
        self._lengths = np.unique(lengths[lengths > 0])  # (G,)
        starts = np.zeros((self._lengths.size, S))
        for g, n in enumerate(self._lengths):
            np.add.at(starts[g], first[lengths == n], 1.0)
        self._starts = starts / lengths.size  # (G, S), the 1/N of mu_E
        self._num_states = S

    def __call__(self, policy: np.ndarray) -> np.ndarray:
        """(S,) visitation of ``policy``, an (S, A) array of action probabilities."""
        S = self._num_states
        flow = (policy[:, :, None] * self._probs).reshape(-1)  # (S*A*K,)
        rows = np.repeat(np.arange(S), flow.size // S)
        d, out = self._starts.copy(), np.zeros(S)
        G = d.shape[0]
        index = (np.arange(G)[:, None] * S + self._succ[None, :]).reshape(-1)
        for t in range(int(self._lengths.max())):
            active = self._lengths > t
            out += self._discount**t * d[active].sum(axis=0)
            mass = (d[:, rows] * flow[None, :]).reshape(-1)
            d = np.bincount(index, weights=mass, minlength=G * S).reshape(G, S)
        return out
