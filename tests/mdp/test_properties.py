"""Property tests: random small MDPs against independent dense-numpy computations.

Hypothesis draws *batches* of random tabular MDPs (generated with numpy from a
drawn seed); each batch is solved by the library in one jitted call
(``lax.map`` or ``vmap`` over the MDPs) and every MDP in it is checked, in float64, against numpy computed here from
the dense (S, A, S) tensor -- never against the library itself:

1. soft value iteration meets the soft Bellman equation
   ``Q = r + gamma P V``, ``V = logsumexp_a Q`` and lies within
   ``tol / (1 - gamma)`` of the fixed point (found by Newton's method);
2. greedy value iteration meets the Bellman optimality equation
   ``V = max_a (r + gamma P V)`` and its greedy action attains the maximum;
3. the discounted occupancy of a policy from a start distribution is
   non-negative, sums to ``1 / (1 - gamma)`` and solves
   ``(I - gamma P_pi^T) D = d0``;
4. the reward gradient of the MaxEnt log-likelihood of generated (padded)
   demonstrations matches central finite differences (step 1e-5) of the numpy
   log-likelihood, to 1e-4 of the gradient's max-norm (floored at 1);
5. that log-likelihood is finite, at most 0, and matches numpy's.

Bounding compilation. JAX compiles once per array shape and discount (the
discount is static in :class:`~dgpirl_ppl.TabularMDP`), and one compilation of
the fused kernel costs seconds while a batch of 40 MDPs then runs in a fraction
of one. So the shape space is a small fixed set of :data:`BUCKETS`, each a
(S, A, K) shape, a discount, the successor layout and the reward layout. Within
a bucket the *effective* size still varies: an MDP uses ``n <= S`` real states
(the rest are absorbing padding states no real state reaches), ``k <= K``
successors (the rest have probability 0 and point anywhere) and ``m <= A``
distinct actions (the rest repeat them). The 8x4x3 buckets cover discounts 0,
0.5, 0.7, 0.9, 0.95 and 0.99, two of them with the grid-world layout (one
successor list shared by all actions, the planners' fast path) and one batched
with ``vmap`` rather than ``lax.map``; the 5x3x2 and 3x2x2 buckets have fewer
states than the solvers' Anderson memory (5); the 1x1x1 bucket is the
degenerate one-state MDP.

Count. Each bucket runs ``EXAMPLES_PER_BUCKET`` hypothesis examples of
``BATCH`` MDPs, and each test asserts that this many MDPs were checked:
``len(BUCKETS) * EXAMPLES_PER_BUCKET * BATCH = 9 * 4 * 40 = 1440`` MDPs per run
(asserted >= 1000 at import), every property checked on each.

Tolerances follow the solvers' documented stopping rules (planning.py,
solvers.py): soft VI stops at ``max|T(V) - V| <= 1e-8`` (floored at 8 ulps of
max|V|), greedy VI at ``max|V_k+1 - V_k| <= 1e-10``, the occupancy solve at a
max-norm step ``<= 1e-12``; a contraction of modulus gamma then bounds the
error by the step over ``1 - gamma``. Each bound below is spelled out where it
is used. (The property tests found that the tighter ``tol * gamma / (1 - gamma)``
that ``soft_value_iteration``'s docstring once promised does not hold for the V
it returns; the last test keeps that counterexample.)
"""

from __future__ import annotations

import functools
import warnings
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, note, settings
from hypothesis import strategies as st

import dgpirl_ppl as dp

EPS = np.finfo(np.float64).eps
#: Defaults in float64 (planning.py / solvers.py docstrings).
SOFT_TOL = 1e-8  # soft VI: max|T(V) - V|, floored at 8 ulps of max|V|
HARD_TOL = 1e-10  # greedy VI: max|V_{k+1} - V_k|
TIE_TOL = 1e-9  # greedy VI: relative tie tolerance
OCC_TOL = 1e-12  # occupancy: max-norm step, relative to max(1, max d0)
#: Rounding slack (relative to the values' scale) for quantities recomputed in numpy.
ROUND = 1e-12

BATCH = 40
EXAMPLES_PER_BUCKET = 4
N_DEMOS, T_DEMOS = 4, 6
FD_STEP = 1e-5
FD_RTOL = 1e-4
R_MAX = 5.0


class Bucket(NamedTuple):
    S: int
    A: int
    K: int
    discount: float
    shared: bool  # the same successor list under every action (grid-world layout)
    per_action: bool  # reward (S, A) rather than (S,)
    vmap: bool = False  # batch with jax.vmap (batched while loops) rather than lax.map


BUCKETS = (
    Bucket(8, 4, 3, 0.0, False, True),
    Bucket(8, 4, 3, 0.5, False, False),
    Bucket(8, 4, 3, 0.9, False, True, vmap=True),
    Bucket(8, 4, 3, 0.99, False, False),
    Bucket(8, 4, 3, 0.95, True, True),
    Bucket(8, 4, 3, 0.7, True, False),
    Bucket(5, 3, 2, 0.3, False, False),
    Bucket(3, 2, 2, 0.8, False, True),
    Bucket(1, 1, 1, 0.9, True, False),
)
PLANNED = len(BUCKETS) * EXAMPLES_PER_BUCKET * BATCH
assert PLANNED >= 1000, PLANNED


def _bucket_id(b: Bucket) -> str:
    layout = "shared" if b.shared else "general"
    reward = "r_sa" if b.per_action else "r_s"
    batching = "-vmap" if b.vmap else ""
    return f"S{b.S}A{b.A}K{b.K}-g{b.discount}-{layout}-{reward}{batching}"


# ---------------------------------------------------------------------------
# generation (numpy)


class Batch(NamedTuple):
    succ: np.ndarray  # (B, S, A, K) int
    probs: np.ndarray  # (B, S, A, K)
    reward: np.ndarray  # (B, S) or (B, S, A)
    policy: np.ndarray  # (B, S, A), for the occupancy
    start: np.ndarray  # (B, S)
    pairs: np.ndarray  # (B, N, T, 2) demonstrated (state, action), -1 padding
    real: np.ndarray  # (B,) number of real (non-padding) states


def _categorical(rng, p):
    """One draw per row of ``p`` (..., n), never an index of probability 0."""
    c = np.cumsum(p, -1)
    u = (1.0 - rng.random(p.shape[:-1] + (1,))) * c[..., -1:]
    idx = (c < u).sum(-1)
    last = p.shape[-1] - 1 - np.argmax(p[..., ::-1] > 0, axis=-1)
    return np.minimum(idx, last)


def _random_mdp(rng, b: Bucket):
    """(succ, probs, n): an S x A x K MDP with n real states."""
    S, A, K = b.S, b.A, b.K
    n = int(rng.integers(1, S + 1))  # real states; the rest are absorbing padding
    m = int(rng.integers(1, A + 1))  # distinct actions; the rest repeat them
    k = int(rng.integers(1, K + 1))  # successors in use; the rest get probability 0
    succ = np.broadcast_to(np.arange(S)[:, None, None], (S, A, K)).copy()
    probs = np.zeros((S, A, K))
    probs[:, :, 0] = 1.0

    # Successor indices, zero-probability slots included, among the real states.
    s_real = rng.integers(0, n, size=(n, 1 if b.shared else m, K))
    s_real = np.repeat(s_real, m, axis=1) if b.shared else s_real
    alpha = rng.choice([0.2, 1.0, 5.0])
    g = rng.gamma(alpha, size=(n, m, k))
    onehot = np.eye(k)[rng.integers(0, k, size=(n, m))]
    style = rng.integers(3)  # stochastic / deterministic / mixed rows
    degenerate = g.sum(-1) == 0  # (gamma draws can underflow)
    if style == 1:
        degenerate |= True
    elif style == 2:
        degenerate |= rng.random((n, m)) < 0.5
    g = np.where(degenerate[..., None], onehot, g)
    p = np.zeros((n, m, K))
    p[..., :k] = g / g.sum(-1, keepdims=True)
    # Absorbing states: a self-loop under every action (split over duplicate slots).
    absorbing = rng.random(n) < rng.choice([0.0, 0.25, 0.6])
    s_real[absorbing] = np.arange(n)[absorbing, None, None]
    src = np.concatenate([np.arange(m), rng.integers(0, m, size=A - m)])
    succ[:n], probs[:n] = s_real[:, src], p[:, src]
    return succ, probs, n


def _random_reward(rng, shape):
    kind = rng.integers(4)
    if kind == 0:
        r = rng.uniform(-R_MAX, R_MAX, shape)
    elif kind == 1:  # integers: exact ties
        r = rng.integers(-5, 6, shape).astype(np.float64)
    elif kind == 2:  # sparse
        r = np.where(rng.random(shape) < 0.2, rng.uniform(-R_MAX, R_MAX, shape), 0.0)
    else:  # constant: ties everywhere
        r = np.full(shape, rng.uniform(-R_MAX, R_MAX))
    return r


def _random_policy(rng, S, A):
    kind = rng.integers(4)
    if kind == 0:
        return np.full((S, A), 1.0 / A)
    if kind == 1:
        return rng.dirichlet(np.full(A, 0.5), size=S)
    if kind == 2:
        return np.eye(A)[rng.integers(0, A, S)]
    logits = 20 * rng.normal(size=(S, A))  # near-deterministic
    p = np.exp(logits - logits.max(-1, keepdims=True))
    return p / p.sum(-1, keepdims=True)


def _random_start(rng, S, n):
    support = np.zeros(S, bool)
    support[: (S if rng.random() < 0.2 else n)] = True
    kind = rng.integers(3)
    if kind == 0:
        d = support.astype(np.float64)
    elif kind == 1:
        d = np.zeros(S)
        d[rng.choice(np.flatnonzero(support))] = 1.0
    else:
        d = np.where(support & (rng.random(S) < 0.7), rng.dirichlet(np.ones(S)), 0.0)
        d[rng.choice(np.flatnonzero(support))] += 0.1
    return d / d.sum()


def _rollout(rng, succ, probs, start):
    """(N, T, 2) trajectories of a random behaviour policy, random lengths, -1 padding."""
    S, A, _ = succ.shape
    behaviour = rng.dirichlet(np.ones(A), size=S)
    pairs = np.full((N_DEMOS, T_DEMOS, 2), -1, np.int64)
    lengths = rng.integers(0, T_DEMOS + 1, N_DEMOS)
    s = _categorical(rng, np.broadcast_to(start, (N_DEMOS, S)))
    for t in range(T_DEMOS):
        a = _categorical(rng, behaviour[s])
        live = t < lengths
        pairs[live, t, 0], pairs[live, t, 1] = s[live], a[live]
        s = succ[s, a, _categorical(rng, probs[s, a])]
    return pairs


def _generate(bucket: Bucket, seed: int, size: int = BATCH) -> Batch:
    rng = np.random.default_rng(seed)
    cols = {f: [] for f in Batch._fields}
    S, A = bucket.S, bucket.A
    for _ in range(size):
        succ, probs, n = _random_mdp(rng, bucket)
        start = _random_start(rng, S, n)
        row = dict(
            succ=succ,
            probs=probs,
            reward=_random_reward(rng, (S, A) if bucket.per_action else (S,)),
            policy=_random_policy(rng, S, A),
            start=start,
            pairs=_rollout(rng, succ, probs, start),
            real=n,
        )
        for f, v in row.items():
            cols[f].append(v)
    return Batch(**{f: np.stack(v) for f, v in cols.items()})


@st.composite
def mdp_batches(draw, bucket: Bucket, size: int = BATCH) -> Batch:
    """A batch of ``size`` random MDPs of ``bucket``'s shape (with policies, starts, demos)."""
    return _generate(bucket, draw(st.integers(0, 2**63 - 1)), size)


# ---------------------------------------------------------------------------
# the library, one compiled kernel per bucket


@functools.cache
def _kernel(discount: float, shared: bool, vmap: bool):
    def one(args):
        mdp, reward, policy, start, pairs = args
        soft = dp.soft_value_iteration(mdp, reward)
        hard = dp.value_iteration(mdp, reward)
        occ = dp.occupancy(mdp, policy, start)
        ll, grad = jax.value_and_grad(lambda r: dp.maxent_log_likelihood(mdp, r, pairs))(reward)
        return dict(
            v=soft.v,
            q=soft.q,
            log_policy=soft.log_policy,
            converged=soft.converged,
            hard_v=hard.v,
            hard_q=hard.q,
            hard_action=hard.action,
            hard_policy=hard.policy,
            hard_converged=hard.converged,
            occupancy=occ,
            ll=ll,
            grad=grad,
        )

    if vmap:
        return jax.jit(jax.vmap(lambda *args: one(args)))
    # lax.map compiles the per-MDP body once, unbatched: on CPU both its compile
    # and its run are several times shorter than vmap's.
    return jax.jit(lambda *args: jax.lax.map(one, args))


def _solve(bucket: Bucket, batch: Batch) -> dict:
    leaves = []
    for i in range(len(batch.real)):  # the library's own validation, eagerly
        mdp = dp.TabularMDP(batch.succ[i], batch.probs[i], bucket.discount)
        assert mdp.shared_successors == bool(np.all(batch.succ[i] == batch.succ[i][:, :1]))
        assert mdp.shared_successors or not bucket.shared
        dp.Demonstrations.from_array(batch.pairs[i]).validate(mdp)
        leaves.append((mdp.successors, mdp.probs))
    # Stack them; the layout flag is the bucket's (the general path is valid for any MDP).
    mdps = dp.TabularMDP.tree_unflatten(
        (bucket.discount, bucket.shared), tuple(jnp.stack(x) for x in zip(*leaves, strict=True))
    )
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        out = _kernel(bucket.discount, bucket.shared, bucket.vmap)(
            mdps,
            jnp.asarray(batch.reward),
            jnp.asarray(batch.policy),
            jnp.asarray(batch.start),
            jnp.asarray(batch.pairs),
        )
        out = jax.block_until_ready(out)
        jax.effects_barrier()
    unconverged = [w for w in caught if issubclass(w.category, dp.ConvergenceWarning)]
    assert not unconverged, str(unconverged[0].message)
    return {k: np.asarray(v) for k, v in out.items()}


# ---------------------------------------------------------------------------
# independent references (numpy, float64, dense)


def _dense(succ, probs):
    """(..., S, A, K) successor lists -> (..., S, A, S) dense transitions."""
    S = succ.shape[-3]
    return np.einsum("...k,...kt->...t", probs, succ[..., None] == np.arange(S))


def _lse(x):
    m = x.max(-1)
    return m + np.log(np.exp(x - m[..., None]).sum(-1))


def _as_sa(reward, bucket):
    """(..., S) or (..., S, A) rewards as (..., S, A)."""
    return reward if bucket.per_action else np.repeat(reward[..., None], bucket.A, -1)


def _expect(P, v):
    """(..., S, A): sum_t P[..., s, a, t] v[..., t]."""
    return (P @ v[..., None, :, None])[..., 0]


def _soft_reference(P, r, gamma):
    """Soft fixed point by Newton's method; broadcasts over leading dims.

    Returns (v, q, log_pi). The Newton step for ``F(v) = logsumexp(r + gamma P v) - v``
    is ``v += (I - gamma P_pi)^-1 F(v)`` with ``pi`` the softmax policy (soft
    policy iteration, in correction form so that rounding stays at the level of
    ``F``); it converges quadratically whatever gamma.
    """
    S = P.shape[-1]
    v = np.zeros(np.broadcast_shapes(P.shape[:-3], r.shape[:-2]) + (S,))
    eye = np.eye(S)
    for _ in range(100):
        q = r + gamma * _expect(P, v)
        lse = _lse(q)
        F = lse - v
        if np.all(np.abs(F).max(-1) <= 256 * EPS * (1.0 + np.abs(v).max(-1))):
            break
        P_pi = np.einsum("...sa,...sat->...st", np.exp(q - lse[..., None]), P)
        v = v + np.linalg.solve(eye - gamma * P_pi, F[..., None])[..., 0]
    else:  # pragma: no cover - the reference itself failed
        raise AssertionError(f"Newton's method did not converge (residual {np.abs(F).max():.3g})")
    return v, q, q - lse[..., None]


def _greedy_reference(P, r, gamma):
    """Optimal (v, q) by Howard's policy iteration (keeps the current action on ties)."""
    S = P.shape[-1]
    act = r.argmax(-1)
    eye = np.eye(S)
    for _ in range(200):
        P_act = np.take_along_axis(P, act[..., None, None], axis=-2)[..., 0, :]
        r_act = np.take_along_axis(r, act[..., None], -1)[..., 0]
        M = eye - gamma * P_act
        v = np.linalg.solve(M, r_act[..., None])[..., 0]
        for _ in range(2):  # iterative refinement: the solve's error is the residual's
            v = v + np.linalg.solve(M, (r_act - (M @ v[..., None])[..., 0])[..., None])[..., 0]
        q = r + gamma * _expect(P, v)
        tie = 1e-12 * np.maximum(1.0, np.abs(q).max((-2, -1)))[..., None]
        keep = np.take_along_axis(q, act[..., None], -1)[..., 0] >= q.max(-1) - tie
        new = np.where(keep, act, q.argmax(-1))
        if np.array_equal(new, act):
            return v, q
        act = new
    raise AssertionError("policy iteration did not converge")  # pragma: no cover


def _log_likelihood(log_pi, pairs):
    """sum over valid steps of log pi(a|s); log_pi (B, ..., S, A), pairs (B, N, T, 2)."""
    B = pairs.shape[0]
    extra = log_pi.ndim - 3
    s, a = pairs[..., 0], pairs[..., 1]
    valid = s >= 0
    s, a = np.where(valid, s, 0).reshape(B, -1), np.where(valid, a, 0).reshape(B, -1)
    b = np.arange(B)[:, None]
    lp = np.moveaxis(log_pi, 0, -3)[..., b, s, a]  # (..., B, N*T)
    lp = np.where(valid.reshape(B, -1), lp, 0.0).sum(-1)
    return np.moveaxis(lp, -1, 0) if extra else lp


# ---------------------------------------------------------------------------
# checks


def _require(name, err, bound, bucket, batch, **extra):
    """Assert err <= bound for every MDP of the batch ((B, ...) arrays); report the worst."""
    err = np.asarray(err, np.float64).reshape(len(batch.real), -1).max(-1)
    bound = np.broadcast_to(np.asarray(bound, np.float64), err.shape)
    ratio = np.where(err <= bound, 0.0, err / np.where(bound > 0, bound, EPS))
    if np.all(err <= bound) and np.all(np.isfinite(err)):
        return
    i = int(np.argmax(np.where(np.isfinite(err), ratio, np.inf)))
    lines = [
        f"{name} fails for MDP {i} of the batch: error {err[i]:.3g} > bound {bound[i]:.3g}",
        f"bucket {_bucket_id(bucket)}, {batch.real[i]} real states",
        f"successors={batch.succ[i].tolist()}",
        f"probs={batch.probs[i].tolist()}",
        f"reward={batch.reward[i].tolist()}",
        f"discount={bucket.discount}",
    ] + [f"{k}={np.asarray(v)[i].tolist()}" for k, v in extra.items()]
    raise AssertionError("\n".join(lines))


def _check_soft(bucket, batch, out, P, r_sa):
    """1. Soft Bellman equation, and the distance to the soft fixed point."""
    g = bucket.discount
    v, q, log_pi = out["v"], out["q"], out["log_policy"]
    assert out["converged"].all()
    scale = 1.0 + np.abs(v).max(-1)
    # The solver stops at max|T(v) - v| <= tol, tol floored at 8 ulps of max|v|.
    tol = np.maximum(SOFT_TOL, 8 * EPS * np.abs(v).max(-1))
    q_np = r_sa + g * _expect(P, v)  # Q = r + gamma P V, from the returned V
    _require("soft Q = r + gamma P V", np.abs(q - q_np), ROUND * scale, bucket, batch)
    resid = np.abs(_lse(q_np) - v)  # V = logsumexp_a Q
    _require("soft V = logsumexp Q", resid, tol + ROUND * scale, bucket, batch)
    lp_np = q_np - _lse(q_np)[..., None]
    _require("soft log-policy", np.abs(log_pi - lp_np), ROUND * scale, bucket, batch)
    _require("soft policy rows sum to 1", np.abs(np.exp(log_pi).sum(-1) - 1), ROUND, bucket, batch)
    # |v - v*| <= |T v - v| / (1 - gamma) for a gamma-contraction.
    v_star, _, _ = _soft_reference(P, r_sa, g)
    _require(
        "soft V near the fixed point",
        np.abs(v - v_star),
        tol / (1 - g) + ROUND * scale,
        bucket,
        batch,
    )


def _check_greedy(bucket, batch, out, P, r_sa):
    """2. Bellman optimality equation, greedy actions, distance to the optimum."""
    g = bucket.discount
    v, q, act = out["hard_v"], out["hard_q"], out["hard_action"]
    assert out["hard_converged"].all()
    scale = 1.0 + np.abs(v).max(-1)
    # V is max_a of the returned Q = T applied to the last iterate v_k, with
    # |v_k+1 - v_k| <= tol: so |T(V) - V| <= gamma tol and |Q - (r + gamma P V)| <= gamma tol.
    step = g * HARD_TOL + ROUND * scale
    bellman = r_sa + g * _expect(P, v)
    _require("greedy V = max_a (r + gamma P V)", np.abs(bellman.max(-1) - v), step, bucket, batch)
    _require("greedy Q = r + gamma P V", np.abs(q - bellman), step, bucket, batch)
    _require("greedy V = max_a Q", np.abs(q.max(-1) - v), ROUND * scale, bucket, batch)
    # The first action within the tie tolerance of the maximum (the documented rule).
    tie = TIE_TOL * np.maximum(1.0, np.abs(q).max((-2, -1)))
    first = np.argmax(q >= v[..., None] - tie[:, None, None], axis=-1)
    _require("greedy action is the first maximiser", (act != first), 0, bucket, batch)
    onehot = np.eye(bucket.A)[act]
    _require("greedy policy is one-hot", np.abs(out["hard_policy"] - onehot), 0, bucket, batch)
    v_star, q_star = _greedy_reference(P, r_sa, g)
    # |T(v_k) - v*| <= gamma / (1 - gamma) * |T(v_k) - v_k|.
    near = g * HARD_TOL / (1 - g) + ROUND * scale
    _require("greedy V near the optimum", np.abs(v - v_star), near, bucket, batch)
    # The greedy action is optimal up to the tie tolerance and twice the error in Q.
    gap = v_star - np.take_along_axis(q_star, act[..., None], -1)[..., 0]
    slack = tie + 2 * (HARD_TOL / (1 - g) + ROUND * scale)
    _require("greedy action is optimal", gap, slack, bucket, batch)


def _check_occupancy(bucket, batch, out, P):
    """3. Occupancy: non-negative, total mass 1 / (1 - gamma), solves the linear system."""
    g = bucket.discount
    S = bucket.S
    D, pi, d0 = out["occupancy"], batch.policy, batch.start
    P_pi = np.einsum("bsa,bsat->bst", pi, P)
    D_np = np.linalg.solve(np.eye(S) - g * np.swapaxes(P_pi, -1, -2), d0[..., None])[..., 0]
    # x - x* = (I - gamma P_pi^T)^-1 (x - f(x)), whose l1 norm is at most 1 / (1 - gamma)
    # times ||x - f(x)||_1 <= S * tol (stopping rule on the max-norm step).
    l1 = S * OCC_TOL / (1 - g) + ROUND / (1 - g)
    _require(
        "occupancy solves (I - gamma P_pi^T) D = d0", np.abs(D - D_np).sum(-1), l1, bucket, batch
    )
    _require(
        "occupancy sums to 1 / (1 - gamma)", np.abs(D.sum(-1) - 1 / (1 - g)), l1, bucket, batch
    )
    _require("occupancy is non-negative", np.maximum(-D, 0), 0, bucket, batch)
    _require("occupancy is >= the start mass", np.maximum(d0 - D, 0), l1, bucket, batch)


def _check_likelihood(bucket, batch, out, P, r_sa):
    """4 and 5. The log-likelihood and its gradient against numpy finite differences."""
    g = bucket.discount
    ll, grad = out["ll"], out["grad"]
    _, _, lp_star = _soft_reference(P, r_sa, g)
    ll_np = _log_likelihood(lp_star, batch.pairs)
    steps = (batch.pairs[..., 0] >= 0).sum((-2, -1))
    _require("log-likelihood is finite", ~np.isfinite(ll), 0, bucket, batch)
    _require("log-likelihood <= 0", np.maximum(ll, 0), 0, bucket, batch)
    _require(
        "no demonstrated step, log-likelihood 0",
        np.where(steps == 0, np.abs(ll), 0),
        0,
        bucket,
        batch,
    )
    # log pi = Q - logsumexp Q moves by at most 2 gamma |v - v*| <= 2 gamma tol / (1 - gamma).
    scale = 1.0 + np.abs(lp_star).max((-2, -1))
    per_step = 2 * g * SOFT_TOL / (1 - g) + ROUND * scale
    _require("log-likelihood matches numpy", np.abs(ll - ll_np), steps * per_step, bucket, batch)

    # Central differences of the numpy log-likelihood, all perturbations at once. (Those
    # of the library's own value would measure its solver noise, up to
    # tol / (1 - gamma) = 1e-6 per evaluation, over a 1e-5 step.)
    reward = batch.reward
    B, n = reward.shape[0], reward[0].size
    E = np.eye(n).reshape((n,) + reward.shape[1:])
    pert = reward[:, None] + FD_STEP * np.concatenate([E, -E])[None]  # (B, 2n, ...)
    _, _, lp = _soft_reference(P[:, None], _as_sa(pert, bucket), g)
    ll_pert = _log_likelihood(lp, batch.pairs)  # (B, 2n)
    fd = ((ll_pert[:, :n] - ll_pert[:, n:]) / (2 * FD_STEP)).reshape(reward.shape)
    mag = np.abs(fd).reshape(B, -1).max(-1)
    _require(
        "gradient matches central differences",
        np.abs(grad - fd).reshape(B, -1).max(-1),
        FD_RTOL * np.maximum(mag, 1.0),
        bucket,
        batch,
        grad=grad,
        fd=fd,
        pairs=batch.pairs,
    )


@pytest.mark.parametrize("bucket", BUCKETS, ids=_bucket_id)
def test_random_mdps(bucket):
    """All five properties on EXAMPLES_PER_BUCKET batches of BATCH random MDPs."""
    checked = []

    @settings(max_examples=EXAMPLES_PER_BUCKET, deadline=None, derandomize=True, database=None)
    @given(batch=mdp_batches(bucket))
    def run(batch):
        note(f"bucket {_bucket_id(bucket)}")
        out = _solve(bucket, batch)
        P = _dense(batch.succ, batch.probs)
        r_sa = _as_sa(batch.reward, bucket)
        _check_soft(bucket, batch, out, P, r_sa)
        _check_greedy(bucket, batch, out, P, r_sa)
        _check_occupancy(bucket, batch, out, P)
        _check_likelihood(bucket, batch, out, P, r_sa)
        checked.append(len(batch.real))

    run()
    assert sum(checked) >= EXAMPLES_PER_BUCKET * BATCH, checked


def test_soft_error_within_documented_bound():
    """The documented bound, tol / (1 - discount), on the two-state MDP where the property
    tests found the docstring's earlier tol * discount / (1 - discount) to fail (1.24e-8 > 1e-8)."""
    succ = np.array([[[1], [0]], [[0], [0]]])
    mdp = dp.TabularMDP(succ, np.ones((2, 2, 1)), discount=0.5)
    reward = np.array([4.0, 1.0])
    sol = dp.soft_value_iteration(mdp, reward)
    assert bool(sol.converged)
    P = _dense(succ, np.ones((2, 2, 1)))
    v_star, _, _ = _soft_reference(P, np.repeat(reward[:, None], 2, 1), 0.5)
    error = np.abs(np.asarray(sol.v) - v_star).max()
    assert error <= SOFT_TOL / (1 - 0.5)  # the documented bound
    assert error > SOFT_TOL * 0.5 / (1 - 0.5)  # the tighter one does not hold for V
