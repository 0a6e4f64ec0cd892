"""Checks of a fit that need no true reward: run_method's warnings.

A fit can end at a reward that explains the demonstrations to the model (its
soft policy) and still plans badly: on deterministic FrozenLake with tiles and
a cell's row and column as features, DGP-IRL at the authors' reward prior put
its largest reward on frozen cells beside the absorbing goal, so the greedy
policy stopped there, as far from the goal as a zero reward gets, while the
fit reported nothing but ``converged=False`` (which most good fits report at a
fixed step budget). :func:`fit_checks` runs three checks after every
:func:`~dgpirl_ppl.experiments.run_method` fit and warns with a
:class:`ConvergenceWarning` that names what to try:

* :func:`loss_still_falling`: the loss still clearly falling at the end;
* :func:`policy_agreement`: the greedy policy takes the demonstrated actions no
  more often than a uniformly random policy;
* :func:`terminal_reach`: on a deterministic MDP, the demonstrations end in
  absorbing states none of which the greedy policy reaches more often than a
  uniformly random policy.

Each costs one greedy value iteration on the training MDP at most (the last
two share it) and a few pushes of a state distribution.
"""

from __future__ import annotations

import math
import os
import sys
import warnings
from typing import Any

import jax
import numpy as np

from ..inference.engine.fit import REPORT_TOL
from ..mdp import Demonstrations, value_iteration
from ..mdp.gymnasium import Episodes

__all__ = [
    "ConvergenceWarning",
    "FALLING_TOL",
    "fit_checks",
    "loss_still_falling",
    "policy_agreement",
    "terminal_reach",
]


def as_demos(demos: Any) -> Demonstrations:
    if isinstance(demos, Demonstrations):
        return demos
    if isinstance(demos, Episodes):
        return demos.demonstrations
    return Demonstrations.from_array(demos)


def episode_ends(demos: Any) -> np.ndarray | None:
    """(N,) the state each demonstration's episode ended in after its last step
    (-1: not known), where ``demos`` are :class:`~dgpirl_ppl.mdp.gymnasium.Episodes`
    (:attr:`~dgpirl_ppl.mdp.gymnasium.Episodes.ends`); None for demonstrations,
    whose last state is where they end."""
    return demos.ends if isinstance(demos, Episodes) else None


class ConvergenceWarning(UserWarning):
    """A fit that :func:`run_method` returns but that is probably not the answer.

    Raised (as a warning) by three checks after every fit, each naming what to try
    (``check`` on the warning says which):

    * ``"loss"``: the fit did not converge and its loss was still clearly falling
      when the steps ran out (:func:`loss_still_falling`): pass more ``steps=``.
      The probabilistic methods only.
    * ``"agreement"``: the learned reward's greedy policy takes the
      demonstrated action no more often than a uniformly random policy would,
      or ties every action wherever the demonstrations go
      (:func:`policy_agreement`). Every method.
    * ``"reach"``: the demonstrations end in absorbing states (a goal, a
      terminal state of ``from_gymnasium``; on a stochastic MDP those where
      they end by choice), none of which the learned reward's greedy policy
      reaches more often than a uniformly random policy does
      (:func:`terminal_reach`). Every method.

    Turn them off with ``run_method(..., warn=False)`` (which skips the checks)
    or the ``warnings`` filters
    (``warnings.simplefilter("ignore", dgpirl_ppl.experiments.ConvergenceWarning)``).
    Not the planner's :class:`dgpirl_ppl.mdp.ConvergenceWarning` (a
    ``RuntimeWarning``: a value-iteration solve that stopped at its iteration cap).
    """

    #: which check fired (``"loss"``, ``"agreement"`` or ``"reach"``)
    check: str = ""


#: :func:`loss_still_falling`'s threshold: the relative fall of the window-averaged
#: loss over the last window that counts as still falling, ten times the relative
#: change :attr:`~dgpirl_ppl.inference.FitResult.converged` tolerates
#: (``REPORT_TOL`` = 1e-4). DESIGN-NOTES.md, "Fits that never fail silently": at
#: the recommended 500 steps no fit on object world 16x16 (16 demonstrations,
#: seeds 0-5) reaches it, where most report ``converged=False``.
FALLING_TOL = 10 * REPORT_TOL

#: The windows :func:`loss_still_falling` compares (each of ``window`` steps).
FALLING_WINDOWS = 3


def loss_still_falling(result: Any) -> dict[str, Any] | None:
    """Whether a fit's loss was still clearly falling when its steps ran out.

    ``converged=False`` alone is not that: at the recommended fixed step counts
    Adam's window-averaged loss keeps moving by more than ``REPORT_TOL`` = 1e-4
    (relative) on most good fits, by a few parts in 1e4 of a loss that does
    not fall any more. Here the best restart's loss trace is cut into its last
    :data:`FALLING_WINDOWS` windows (``fit``'s ``window``, 20 steps, or a third
    of a shorter trace); the loss is still falling when each window's mean is
    below the one before and the last fall exceeds :data:`FALLING_TOL` (1e-3)
    relative.

    Args:
        result: a :class:`~dgpirl_ppl.inference.FitResult`.

    Returns:
        None when the fit converged, its trace is too short to tell (under
        :data:`FALLING_WINDOWS` steps) or the loss is not clearly falling; else
        ``{"steps", "means", "fall"}``: the steps run, the windows' mean losses
        and the last relative fall.
    """
    if bool(getattr(result, "converged", True)):
        return None
    try:
        trace = np.asarray(result.best_losses, np.float64)
    except (AttributeError, TypeError, ValueError):
        return None
    window = int((getattr(result, "info", None) or {}).get("window") or 20)
    window = min(window, trace.size // FALLING_WINDOWS)
    if window < 1:
        return None
    tail = trace[trace.size - FALLING_WINDOWS * window :].reshape(FALLING_WINDOWS, window)
    if np.isnan(tail).all(axis=1).any():
        return None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # an all-inf window
        means = np.nanmean(tail, axis=1)
    if not np.all(np.isfinite(means)) or not np.all(np.diff(means) < 0):
        return None
    fall = float((means[-2] - means[-1]) / max(abs(means[-2]), abs(means[-1]), 1e-12))
    if fall <= FALLING_TOL:
        return None
    return {"steps": int(trace.size), "means": means.tolist(), "fall": fall}


def policy_agreement(mdp: Any, reward: Any, demos: Any, *, solution: Any = None) -> dict[str, Any]:
    """How often the learned reward's greedy policy takes the demonstrated action.

    No true reward needed: over the demonstrated steps (s, a), the fraction
    where a is among the greedy optimal actions of ``reward``
    (:func:`~dgpirl_ppl.mdp.value_iteration`'s Q, ties within its tolerance),
    against the fraction a uniformly random policy would get, the mean of
    (number of greedy actions) / A. Steps in states where every action is greedy
    (an absorbing goal or hole, where every action is alike, or a flat reward)
    carry no information and are left out.

    Args:
        mdp: the :class:`~dgpirl_ppl.mdp.TabularMDP`.
        reward: (S,) or (S, A) learned reward.
        demos: :class:`~dgpirl_ppl.mdp.Demonstrations` or an (N, T, 2) array.
        solution: the greedy :func:`~dgpirl_ppl.mdp.value_iteration` of ``reward``
            on ``mdp``, if already computed.

    Returns:
        ``{"agreement", "chance", "steps", "all_steps"}``: the two fractions over
        the ``steps`` informative demonstrated steps (NaN where there are none),
        of ``all_steps`` valid ones.
    """
    demos = as_demos(demos)
    sol = value_iteration(mdp, jax.numpy.asarray(reward)) if solution is None else solution
    wide = np.asarray(sol.q).dtype.itemsize > 4
    q = np.asarray(sol.q, np.float64)
    tie = (1e-9 if wide else 1e-5) * max(1.0, float(np.max(np.abs(q))))  # value_iteration's
    greedy = q >= q.max(axis=1, keepdims=True) - tie
    n_greedy = greedy.sum(axis=1)
    A = q.shape[1]
    states, actions = np.asarray(demos.states), np.asarray(demos.actions)
    valid = np.arange(states.shape[1])[None, :] < np.asarray(demos.lengths)[:, None]
    s, a = states[valid], actions[valid]
    informative = n_greedy[s] < A
    s, a = s[informative], a[informative]
    if s.size == 0:
        agreement = chance = math.nan
    else:
        agreement = float(np.mean(greedy[s, a]))
        chance = float(np.mean(n_greedy[s] / A))
    return {"agreement": agreement, "chance": chance, "steps": int(s.size),
            "all_steps": int(valid.sum())}  # fmt: skip


def absorbing_states(mdp: Any) -> np.ndarray:
    """(S,) bool: the states every action keeps the agent in with probability 1."""
    succ, probs = np.asarray(mdp.successors), np.asarray(mdp.probs, np.float64)
    if succ.ndim == 2:  # shared successors (S, K)
        succ = np.broadcast_to(succ[:, None, :], probs.shape)
    stay = np.sum(np.where(succ == np.arange(succ.shape[0])[:, None, None], probs, 0.0), axis=-1)
    return np.all(stay > 1.0 - 1e-9, axis=-1)


def deterministic(mdp: Any) -> bool:
    """Whether every action of every state has a single successor (probability 1)."""
    return bool(np.all(np.max(np.asarray(mdp.probs, np.float64), axis=-1) > 1.0 - 1e-9))


def _push(mdp: Any, policy: np.ndarray, d: np.ndarray, steps: int) -> np.ndarray:
    """(N, S) state distributions after ``steps`` steps of ``policy`` from ``d`` (N, S)."""
    succ, probs = np.asarray(mdp.successors), np.asarray(mdp.probs, np.float64)
    if succ.ndim == 2:
        succ = np.broadcast_to(succ[:, None, :], probs.shape)
    S = d.shape[1]
    w = policy[:, :, None] * probs  # (S, A, K): P(s' = succ[s, a, k] | s) under the policy
    rows = np.repeat(np.arange(S), w.shape[1] * w.shape[2])
    cols, vals = succ.reshape(-1), w.reshape(-1)
    M = np.zeros((S, S))
    np.add.at(M, (rows, cols), vals)  # (S, S) the policy's transition matrix
    for _ in range(steps):
        d = d @ M
    return d


def terminal_reach(
    mdp: Any, reward: Any, demos: Any, *, solution: Any = None, ends: Any = None
) -> dict[str, Any]:
    """Whether the learned reward's greedy policy gets where the demonstrations end.

    No true reward needed. On a deterministic MDP (every action has one
    successor) a demonstration ends where its demonstrator chose to go; on a
    stochastic one the ends are partly accidents (a slippery map's holes, which
    a good policy reaches less often than a random one), so only the absorbing
    states where the demonstrations end :data:`CHOSEN_END_RATIO` times as often
    as a uniform policy would, from their starts within their length (and at
    least twice), count. Take the demonstrations whose last state is absorbing
    (:func:`absorbing_states`: a goal, a hole, a terminal state of
    :meth:`~dgpirl_ppl.mdp.TabularMDP.from_gymnasium`), grouped by that state.
    For each such end state: the probability that the greedy policy of
    ``reward`` (the policy EVD scores, :func:`~dgpirl_ppl.mdp.value_iteration`),
    started where each of its demonstrations began, is there after twice the
    demonstrations' length, against the same probability for a uniformly
    random policy (each the mean over its demonstrations). A reward explains
    where the demonstrations go when its greedy policy reaches at least one of
    their ends more often than chance (a hole it avoids is not held against it);
    the best end state is reported.

    Args:
        mdp: the :class:`~dgpirl_ppl.mdp.TabularMDP`.
        reward: (S,) or (S, A) learned reward.
        demos: :class:`~dgpirl_ppl.mdp.Demonstrations` or an (N, T, 2) array.
        solution: the greedy :func:`~dgpirl_ppl.mdp.value_iteration` of ``reward``
            on ``mdp``, if already computed.
        ends: (N,) integers, the state each demonstration's episode ended in
            after its last step, -1 where not known (there its last state
            counts): logged episodes stop where the environment terminates
            them, and the terminal state itself is not among the
            demonstrations (no action is taken there;
            :attr:`~dgpirl_ppl.mdp.gymnasium.Episodes.ends`). ``demos`` may
            be the :class:`~dgpirl_ppl.mdp.gymnasium.Episodes` themselves,
            whose ends are then read when ``ends`` is None.

    Returns:
        ``{"reach", "chance", "state", "demos", "ends", "steps"}``: for the end
        state ``state`` where the greedy policy's probability most exceeds
        chance's, the two probabilities within ``steps`` steps; ``demos`` the
        demonstrations that end in an absorbing state, ``ends`` how many
        distinct states they end in. ``demos`` 0 (``reach``, ``chance`` NaN,
        ``state`` None) where none does (none by choice, on a stochastic MDP).
    """
    if ends is None:
        ends = episode_ends(demos)
    demos = as_demos(demos)
    absorbing = absorbing_states(mdp)
    states = np.asarray(demos.states)
    lengths = np.asarray(demos.lengths)
    last = states[np.arange(states.shape[0]), np.maximum(lengths - 1, 0)]
    if ends is not None:  # where the episodes ended after their last steps
        after = np.asarray(ends)
        S = absorbing.shape[0]
        if after.shape != (states.shape[0],) or not np.issubdtype(after.dtype, np.integer):
            raise ValueError(
                f"ends must be ({states.shape[0]},) integers, one per demonstration; got "
                f"shape {after.shape}, dtype {after.dtype}"
            )
        if ((after < -1) | (after >= S)).any():
            raise ValueError(f"ends must be states in [0, {S}) or -1 (not known)")
        last = np.where(after >= 0, after, last)
    ends = (lengths > 0) & absorbing[last]
    steps = 2 * int(states.shape[1])
    S, A = absorbing.shape[0], int(mdp.num_actions)
    if ends.any() and not deterministic(mdp):
        ends &= _chosen_ends(mdp, states[lengths > 0, 0], last[ends], int(states.shape[1]))[last]
    if not ends.any():
        return {"reach": math.nan, "chance": math.nan, "state": None, "demos": 0, "ends": 0,
                "steps": steps}  # fmt: skip
    if solution is None:
        solution = value_iteration(mdp, jax.numpy.asarray(reward))
    greedy = np.asarray(solution.policy, np.float64)
    first, target = states[ends, 0], last[ends]
    d0 = np.zeros((first.size, S))
    d0[np.arange(first.size), first] = 1.0
    rows = np.arange(first.size)
    reach = _push(mdp, greedy, d0, steps)[rows, target]
    chance = _push(mdp, np.full((S, A), 1.0 / A), d0, steps)[rows, target]
    targets = np.unique(target)
    per = [
        (float(np.mean(reach[target == g])), float(np.mean(chance[target == g]))) for g in targets
    ]
    best = int(np.argmax([r - c for r, c in per]))
    return {"reach": per[best][0], "chance": per[best][1], "state": int(targets[best]),
            "demos": int(ends.sum()), "ends": int(targets.size), "steps": steps}  # fmt: skip


#: On a stochastic MDP, an absorbing state counts as an end the demonstrations
#: chose (:func:`terminal_reach`) where at least this many times as many of them
#: end there as a uniformly random policy would, in their length, from their starts.
CHOSEN_END_RATIO = 2.0


def _chosen_ends(mdp: Any, starts: np.ndarray, ends: np.ndarray, length: int) -> np.ndarray:
    """(S,) bool: the absorbing states where at least two demonstrations end, and
    :data:`CHOSEN_END_RATIO` times as many as a uniform policy's share from ``starts``
    (the demonstrations' first states) within ``length`` steps: where a stochastic
    MDP's demonstrations end by choice, not by accident (a slippery map's holes)."""
    S, A = int(mdp.num_states), int(mdp.num_actions)
    d0 = np.zeros((starts.size, S))
    d0[np.arange(starts.size), starts] = 1.0
    chance = _push(mdp, np.full((S, A), 1.0 / A), d0, length).mean(0)
    count = np.bincount(ends, minlength=S)
    return (count >= 2) & (count / starts.size >= CHOSEN_END_RATIO * chance)


def _stacklevel() -> int:
    """warnings.warn's stacklevel (called from the function that warns) of the
    first frame outside the package: the user's call of run_method."""
    package = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    level, frame = 2, sys._getframe(2)  # level 1 is _warn, 2 its caller
    while frame is not None and os.path.abspath(frame.f_code.co_filename).startswith(package):
        frame, level = frame.f_back, level + 1
    return level


def _warn(check: str, message: str) -> None:
    w = ConvergenceWarning(message)
    w.check = check
    warnings.warn(w, stacklevel=_stacklevel())


def fit_checks(rm: Any, mdp: Any, demos: Any, ends: Any = None, who: str | None = None) -> None:
    """run_method's checks of a fit (see :class:`ConvergenceWarning`): ``rm`` a
    :class:`~dgpirl_ppl.experiments.RewardModel` (its ``method``, ``fit``, ``reward``);
    ``ends`` as for :func:`terminal_reach`; ``who`` the warnings' opening words
    (default ``run_method('<method>')``)."""
    name = rm.method
    who = who or f"run_method({name!r})"
    falling = loss_still_falling(rm.fit) if rm.fit is not None else None
    if falling is not None:
        m = falling["means"]
        steps = falling["steps"]
        _warn(
            "loss",
            f"{who}: the fit did not converge and its loss was still falling "
            f"when its {steps} steps ran out (the mean loss of its last {len(m)} windows: "
            + " -> ".join(f"{v:.6g}" for v in m)
            + f", a fall of {falling['fall']:.1e} relative in the last): the reward is not "
            f"the optimum yet; pass more steps (steps={2 * steps}, say)",
        )
    if mdp is None or demos is None:
        return
    demos = as_demos(demos)
    solution = value_iteration(mdp, jax.numpy.asarray(rm.reward))
    agree = policy_agreement(mdp, rm.reward, demos, solution=solution)
    if agree["all_steps"] == 0:
        return
    more = (
        "more steps= (or restarts=)"
        if rm.fit is not None
        else "another method (maxent, gpirl, dgpirl)"
    )
    state_action = " (state-action features (S, A, F) where it prefers one of two actions "
    state_action += "with the same outcome)"
    if np.ndim(rm.reward) == 2:  # the fit had state-action features already
        state_action = ""
    advice = (
        f"try {more}, features that describe what the expert cares about{state_action}, or "
        "more demonstrations; where the demonstrations themselves look random, no reward "
        "can be learned from them"
    )
    if name == "dgpirl":
        factor = (getattr(rm, "options", None) or {}).get("reward_variance_factor")
        advice += (
            "; for dgpirl also another reward prior (reward_variance_factor="
            + ("0.001" if factor is None or factor >= 0.01 else "1.0")
            + f", now {factor}) or binary features alone (tiles, one-hots)"
        )
    if agree["steps"] == 0:
        _warn(
            "agreement",
            f"{who}: the learned reward's greedy policy ties every action in "
            f"every demonstrated state ({agree['all_steps']} steps): the reward is flat where "
            f"the demonstrations go and does not explain them; {advice}",
        )
    elif agree["agreement"] <= agree["chance"]:
        _warn(
            "agreement",
            f"{who}: the learned reward's greedy policy takes the demonstrated "
            f"action in {agree['agreement']:.1%} of the {agree['steps']} demonstrated steps "
            f"where its choice matters, no more often than a uniformly random policy would "
            f"({agree['chance']:.1%}): the reward does not explain the demonstrations; {advice}",
        )
    reach = terminal_reach(mdp, rm.reward, demos, solution=solution, ends=ends)
    if reach["demos"] and reach["reach"] <= reach["chance"]:
        _warn(
            "reach",
            f"{who}: {reach['demos']} demonstrations end in absorbing states "
            f"(a goal, a terminal state), and the learned reward's greedy policy, started where "
            f"they began, reaches none of those {reach['ends']} states more often than a "
            f"uniformly random policy does (at best state {reach['state']}: probability "
            f"{reach['reach']:.3f} within {reach['steps']} steps, against {reach['chance']:.3f}): "
            f"the reward does not lead where the demonstrations go (its largest values are "
            f"elsewhere); {advice}",
        )
