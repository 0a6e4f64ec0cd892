"""The soft Bellman solve's two layouts and its hand-written derivative, in float64."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from numpy.testing import assert_allclose

import dgpirl_ppl as dp
from dgpirl_ppl.mdp import soft
from dgpirl_ppl.mdp.tabular import predecessor_index

from . import reference as ref

GAMMA = 0.9
TOL = 1e-13


def _values(mdp, r_sa):
    v, info = soft.soft_values(mdp, r_sa, jnp.zeros(mdp.num_states), TOL, 5000, 5)
    return v


@pytest.fixture(params=["shared", "general"])
def problem(request):
    S, A, K = 10, 3, 3
    succ, probs = ref.random_mdp(11, S, A, K)
    if request.param == "shared":
        succ = np.broadcast_to(succ[:, :1], succ.shape).copy()
    mdp = dp.TabularMDP(succ, probs, GAMMA)
    assert mdp.shared_successors == (request.param == "shared")
    r_sa = jnp.asarray(np.random.default_rng(1).normal(size=(S, A)))
    return mdp, r_sa, ref.dense(succ, probs)


@pytest.mark.parametrize("unroll_max", [soft.UNROLL_MAX, 0])
def test_both_layouts_match_dense_value_iteration(problem, unroll_max, monkeypatch):
    """Unrolled sums and array reductions give the dense reference's V and gradient."""
    mdp, r_sa, P = problem
    monkeypatch.setattr(soft, "UNROLL_MAX", unroll_max)
    assert soft.layout(mdp, jnp.float64).unrolled == (unroll_max > 0)
    _, v_ref, _ = ref.soft_vi(P, np.asarray(r_sa), GAMMA)
    assert_allclose(_values(mdp, r_sa), v_ref, atol=1e-10)
    # dV/dr by forward and reverse mode against central differences of the reference.
    w = np.random.default_rng(2).normal(size=mdp.num_states)

    def f(r):
        return _values(mdp, r) @ w

    def f_ref(r):
        return ref.soft_vi(P, r, GAMMA)[1] @ w

    g = jax.grad(f)(r_sa)
    h = 1e-6
    fd = np.zeros(r_sa.shape)
    for i in np.ndindex(r_sa.shape):
        e = np.zeros(r_sa.shape)
        e[i] = h
        fd[i] = (f_ref(np.asarray(r_sa) + e) - f_ref(np.asarray(r_sa) - e)) / (2 * h)
    assert_allclose(g, fd, atol=1e-7)
    t = jnp.asarray(np.random.default_rng(3).normal(size=r_sa.shape))
    _, jvp = jax.jvp(f, (r_sa,), (t,))
    assert_allclose(jvp, jnp.sum(g * t), rtol=1e-9)


def test_derivative_in_the_transition_probabilities(problem):
    """The dP term of the tangent: d(w . V)/dP against central differences."""
    mdp, r_sa, _ = problem
    w = np.random.default_rng(4).normal(size=mdp.num_states)

    def f(probs):
        m = dp.TabularMDP.tree_unflatten(
            (mdp.discount, mdp.shared_successors), (mdp.successors, probs)
        )
        return _values(m, r_sa) @ w

    probs = mdp.probs
    g = np.asarray(jax.grad(f)(probs))
    h = 1e-6
    d = np.random.default_rng(5).normal(size=probs.shape)
    fd = (f(probs + h * d) - f(probs - h * d)) / (2 * h)
    assert_allclose(np.sum(g * d), fd, rtol=1e-6)


def test_policy_push_is_the_transpose_of_pull(problem):
    """The hand-written transposed map is JAX's transpose of the forward one."""
    mdp, r_sa, _ = problem
    lay = soft.layout(mdp, jnp.float64)
    pi = jax.nn.softmax(jnp.asarray(np.random.default_rng(6).normal(size=(3, 10))), axis=0)
    w = soft._weights(lay, pi)
    y = jnp.asarray(np.random.default_rng(7).normal(size=10))
    (transposed,) = jax.linear_transpose(lambda x: soft.pull(lay, w, x), y)(y)
    assert_allclose(soft.push(lay, w, y), transposed, atol=1e-14)


@pytest.mark.parametrize("dtype", [jnp.float64, jnp.float32])
@pytest.mark.parametrize("kind", ["shared", "general", "unreachable", "grid"])
def test_gathered_push_is_the_scatter_to_the_bit(kind, dtype):
    """With the predecessor index, push gathers and sums in the scatter's order:
    the same bits as ``segment_sum``, jitted and vmapped, on MDPs with repeated
    successors, states no pair leads to, and the 32x32 grid."""
    if kind == "grid":
        mdp = dp.worlds.objectworld(size=32, seed=0).mdp
    else:
        succ, probs = ref.random_mdp(12, 40, 4, 3)
        succ[:, :, 2] = succ[:, :, 1]  # repeated successors
        if kind == "shared":
            succ = np.broadcast_to(succ[:, :1], succ.shape).copy()
        if kind == "unreachable":
            succ[succ == 7] = 8  # no pair leads to state 7
        mdp = dp.TabularMDP(succ, probs, GAMMA)
        if mdp.predecessors is None:  # a random MDP's in-degrees may spread past the guard
            index = predecessor_index(np.asarray(succ), mdp.shared_successors, np.inf)
            mdp = dp.TabularMDP.tree_unflatten(
                (mdp.discount, mdp.shared_successors), (mdp.successors, mdp.probs, index)
            )
    assert mdp.predecessors is not None
    S, A = mdp.num_states, mdp.num_actions
    rng = np.random.default_rng(13)
    policy = jax.nn.softmax(jnp.asarray(rng.normal(size=(2, S, A)), dtype), axis=-1)
    ys = jnp.asarray(rng.normal(size=(2, S)), dtype)

    def both(policy, y):
        lay, w = soft.policy_operator(mdp, policy)
        return soft.push(lay, w, y), soft.push(lay._replace(pred=None), w, y)

    gathered, scattered = jax.jit(jax.vmap(both))(policy, ys)
    np.testing.assert_array_equal(np.asarray(gathered), np.asarray(scattered))
    assert gathered.dtype == dtype
    P = np.asarray(mdp.to_dense())
    dense = np.einsum("sa,sat,s->t", np.asarray(policy[0], np.float64), P, np.asarray(ys[0]))
    tol = 1e-12 if dtype == jnp.float64 else 1e-4
    assert_allclose(np.asarray(gathered[0]), dense, atol=tol * np.abs(dense).max())


def test_predecessor_index():
    """Row d holds each state's (d+1)-th incoming entry in increasing position,
    one past the end where it has fewer; None for an absorbing hub."""
    succ = np.array([[[1, 1]], [[0, 2]], [[2, 2]]])  # (S=3, A=1, K=2): entries (k, s)
    index = predecessor_index(succ, shared=True)
    # the flat entries k*S + s lead to [1, 0, 2, 1, 2, 2]: state 0 from entry 1,
    # state 1 from entries 0 and 3, state 2 from 2, 4 and 5
    np.testing.assert_array_equal(index, [[1, 0, 2], [6, 3, 4], [6, 6, 5]])
    hub = np.zeros((50, 2, 1), int)  # every pair leads to state 0
    assert predecessor_index(hub, shared=False) is None
    mdp = dp.TabularMDP(hub, np.ones((50, 2, 1)), 0.9)
    assert mdp.predecessors is None  # the scatter then
    lay, w = soft.policy_operator(mdp, jnp.full((50, 2), 0.5))
    assert_allclose(soft.push(lay, w, jnp.ones(50)), np.r_[50.0, np.zeros(49)], rtol=1e-12)


def test_float32_derivative_on_a_large_grid():
    """float32 gradient and JVP of V on the 128x128 grid agree with float64.

    The derivative's program once computed the policy's weights as one
    reduction over a stacked array, which XLA:CPU got wrong in float32 at this
    size only (errors of 130 on derivatives of size 35); see ``soft._weights``.
    """
    from dgpirl_ppl.worlds.grid import grid_transitions

    n = 128
    succ, probs = grid_transitions(n, 0.7)
    rng = np.random.default_rng(0)
    r = rng.normal(size=(n * n, 5))
    w, t = rng.normal(size=n * n), rng.normal(size=(n * n, 5))

    def derivatives(dtype, tol):
        mdp = dp.TabularMDP(succ, np.asarray(probs, dtype), GAMMA)

        def f(r):
            return soft.soft_values(mdp, r, jnp.zeros(n * n, dtype), tol, 2000, 5)[0]

        r_, t_ = jnp.asarray(r, dtype), jnp.asarray(t, dtype)
        grad = jax.jit(jax.grad(lambda r: f(r) @ jnp.asarray(w, dtype)))(r_)
        jvp = jax.jit(lambda r: jax.jvp(f, (r,), (t_,))[1])(r_)
        return np.asarray(grad, np.float64), np.asarray(jvp, np.float64)

    (g64, j64), (g32, j32) = derivatives(jnp.float64, 1e-10), derivatives(jnp.float32, 1e-5)
    assert np.max(np.abs(g32 - g64)) < 1e-3 * np.max(np.abs(g64))
    assert np.max(np.abs(j32 - j64)) < 1e-3 * np.max(np.abs(j64))


@pytest.mark.parametrize("m", [1, 2, 5, 8])
def test_small_spd_solve(m):
    """The written-out Cholesky solve of Anderson's m x m system against numpy."""
    from dgpirl_ppl.mdp.solvers import _spd_solve

    x = np.random.default_rng(m).normal(size=(m, 3 * m))
    a = x @ x.T + 1e-6 * np.eye(m)
    b = np.random.default_rng(m + 1).normal(size=m)
    assert_allclose(_spd_solve(jnp.asarray(a), jnp.asarray(b)), np.linalg.solve(a, b), rtol=1e-8)


def test_anderson_vmapped_equals_one_at_a_time(problem):
    """Vmapped, each element gets its own solve's iterate (to roundoff) and
    iteration count; the loop holds no branch (vmapped, a ``cond`` runs both
    sides) and no LAPACK call (looped per element under ``lapack_unbatched``)."""
    from dgpirl_ppl.mdp.solvers import _anderson_iterate

    mdp, r_sa, P = problem
    rewards = jnp.stack([r_sa * c for c in (0.1, 1.0, 5.0)])

    def solve(r):
        def step(v):
            return jax.nn.logsumexp(r + GAMMA * jnp.einsum("sat,t->sa", P, v), axis=1)

        return _anderson_iterate(step, jnp.zeros(r.shape[0]), 1e-12, 500, 5)

    batched = jax.jit(jax.vmap(solve))(rewards)
    names = _primitives(jax.make_jaxpr(jax.vmap(solve))(rewards).jaxpr)
    assert "while" in names and not names & {"cond", "lu", "triangular_solve", "cholesky"}
    singles = [jax.jit(solve)(r) for r in rewards]
    plain = [ref.soft_vi(P, np.asarray(r), GAMMA)[1] for r in rewards]
    for b, (v, info), want in zip(range(3), singles, plain, strict=True):
        assert_allclose(batched[0][b], v, rtol=1e-14)  # vmapped code rounds alike to an ulp
        assert int(batched[1].iterations[b]) == int(info.iterations)
        assert bool(info.converged) and int(info.iterations) < 120
        assert_allclose(v, want, atol=1e-10)


def _primitives(jaxpr) -> set[str]:
    """The names of every primitive in ``jaxpr`` and the jaxprs inside it."""
    names = set()
    for eqn in jaxpr.eqns:
        names.add(eqn.primitive.name)
        for param in eqn.params.values():
            for sub in param if isinstance(param, list | tuple) else [param]:
                inner = getattr(sub, "jaxpr", None)
                if inner is not None:
                    names |= _primitives(getattr(inner, "jaxpr", inner))
    return names
