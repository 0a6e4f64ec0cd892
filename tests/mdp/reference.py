"""Independent dense-numpy references (float64) for the planning tests."""

from __future__ import annotations

import numpy as np
from scipy.special import logsumexp


def random_mdp(seed: int, S: int, A: int, K: int, self_loops: bool = True):
    """A random sparse MDP: K successors per (s, a), Dirichlet probabilities."""
    rng = np.random.default_rng(seed)
    succ = rng.integers(0, S, size=(S, A, K))
    if self_loops:
        succ[:, 0, 0] = np.arange(S)  # action 0 may stay put
    probs = rng.dirichlet(np.ones(K), size=(S, A))
    return succ, probs


def dense(succ, probs):
    S, A, K = succ.shape
    P = np.zeros((S, A, S))
    for s in range(S):
        for a in range(A):
            for k in range(K):
                P[s, a, succ[s, a, k]] += probs[s, a, k]
    return P


def as_sa(reward, A):
    reward = np.asarray(reward, np.float64)
    return np.repeat(reward[:, None], A, 1) if reward.ndim == 1 else reward


def soft_vi(P, reward, gamma, tol=1e-14, max_iter=100_000):
    r = as_sa(reward, P.shape[1])
    v = np.zeros(P.shape[0])
    for _ in range(max_iter):
        q = r + gamma * P @ v
        v_new = logsumexp(q, axis=1)
        if np.abs(v_new - v).max() < tol:
            v = v_new
            break
        v = v_new
    q = r + gamma * P @ v
    return q, v, np.exp(q - v[:, None])


def hard_vi(P, reward, gamma, tol=1e-14, max_iter=100_000):
    r = as_sa(reward, P.shape[1])
    v = np.zeros(P.shape[0])
    for _ in range(max_iter):
        v_new = (r + gamma * P @ v).max(1)
        if np.abs(v_new - v).max() < tol:
            v = v_new
            break
        v = v_new
    q = r + gamma * P @ v
    return q, q.max(1), q.argmax(1)


def policy_value(P, policy, reward, gamma):
    r = as_sa(reward, P.shape[1])
    P_pi = np.einsum("sa,sat->st", policy, P)
    r_pi = (policy * r).sum(1)
    return np.linalg.solve(np.eye(P.shape[0]) - gamma * P_pi, r_pi)


def occupancy(P, policy, gamma, start=None):
    S = P.shape[0]
    start = np.full(S, 1.0 / S) if start is None else start
    P_pi = np.einsum("sa,sat->st", policy, P)
    return np.linalg.solve(np.eye(S) - gamma * P_pi.T, start)
