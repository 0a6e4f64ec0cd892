# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#       format_version: '1.3'
#       jupytext_version: 1.19.8
#   kernelspec:
#     display_name: Python 3 (ipykernel)
#     language: python
#     name: python3
# ---

# %% [markdown]
# # Your environment: a gymnasium problem from logs to rewards
#
# What a researcher with an environment of their own and logs of an expert in
# it does, end to end, on gymnasium's toy-text problems:
#
# 1. turn the environment into a `TabularMDP` (`TabularMDP.from_gymnasium`:
#    terminal states absorbing, the environment's own start distribution);
# 2. record an expert's episodes through the real `env.step`
#    (`dgpirl_ppl.mdp.gymnasium.record`): ragged, each as long as the
#    environment let it run, turned into `Demonstrations` with
#    `Demonstrations.from_episodes`;
# 3. fit every method with `run_method` and read the warnings it gives
#    (`dgpirl_ppl.experiments.ConvergenceWarning`);
# 4. estimate the transition model from the same logs
#    (`TabularMDP.from_transitions`) and fit with it instead of the true one;
# 5. a reward that depends on the action (slippery CliffWalking), learned from
#    state-action features;
# 6. carry the learned rewards to new FrozenLake maps (`rm.predict`).
#
# The environment's own reward (`gymnasium_reward`) is used for two things
# only: to make the expert, and to score the learned rewards by their expected
# value difference (EVD: how much worse, under the true reward, the greedy policy
# of the learned reward does from the environment's start than the optimal
# policy; 0 is as good as the truth).
#
# Float64 first, as in notebook 01 (the library never switches it itself). `DGPIRL_SMALL=1` runs everything on the 4x4 lake with few steps (the tests do); the stored outputs are the full run's.

# %%
import os
import time
import types
import warnings

warnings.filterwarnings("ignore", message="IProgress not found")  # tqdm, no ipywidgets

SMALL = os.environ.get("DGPIRL_SMALL") == "1"  # a quick run on the 4x4 lake (the tests)

import jax

jax.config.update("jax_enable_x64", True)

import gymnasium as gym
import matplotlib as mpl
import numpy as np
import pandas as pd
from gymnasium.envs.toy_text.frozen_lake import generate_random_map
from matplotlib.figure import Figure

import dgpirl_ppl as dp
from dgpirl_ppl.experiments import ConvergenceWarning, policy_agreement, run_method
from dgpirl_ppl.mdp import (
    Demonstrations,
    TabularMDP,
    gymnasium_features,
    gymnasium_reward,
    state_action_features,
)
from dgpirl_ppl.mdp.gymnasium import record

# %matplotlib inline
# %config InlineBackend.figure_format = "png"
mpl.rcParams["figure.dpi"] = 72

MAP = "4x4" if SMALL else "8x8"  # the FrozenLake map the methods learn on
NUM_EPISODES = 16 if SMALL else 64  # logged expert episodes
MAX_STEPS = 100  # the most steps per episode (FrozenLake's own time limit)
NUM_MAPS = 2 if SMALL else 8  # new random maps for transfer
METHODS = ("maxent", "gpirl", "dgpirl", "mmp", "mwal", "learch")
WEAK = ("maxent",) if SMALL else METHODS  # fitted on the weaker expert's logs
TWO = ("maxent",) if SMALL else ("maxent", "dgpirl")  # with a learned model; on CliffWalking
# run_method's recommended settings in the full run; few steps in the quick one
OPTIONS = (
    {"maxent": dict(steps=5), "dgpirl": dict(steps=5), "gpirl": dict(steps=3, restarts=1)}
    if SMALL
    else {}
)
print("quick run (DGPIRL_SMALL=1)" if SMALL else "full run")

# %% [markdown]
# ## The environment as an MDP
#
# Slippery FrozenLake: every move goes the intended way, or to either side of
# it, with probability 1/3 each; an episode ends in a hole (H) or at the goal
# (G), whose entry pays 1. `from_gymnasium` reads the model the toy-text
# environments expose (`env.unwrapped.P`) and makes the terminal states
# absorbing; `gymnasium_reward` is the (S, A) expected immediate reward, kept
# for scoring.
#
# Two sets of state features, both computed from the map alone so that they
# exist on any other map too: "tiles, row, col", which `gymnasium_features(env)`
# gives for FrozenLake (the tile's one-hot S/F/H/G next to the cell's row and
# column scaled to [0, 1]), and the tiles alone. On the
# tiles every feature is 0 or 1, and `run_method("dgpirl", ...)` then uses the
# DGP-IRL authors' structure for binary features
# (`recommended_options` below); on the mixed "tiles, row, col" features it keeps the
# input-connected model and chooses its reward prior by the bound: a prior a
# thousandth of the authors' from the prior's start, or the authors' started at
# MaxEnt's reward, whichever fit ends at the lower loss
# (`rm.options["reward_prior_losses"]`).


# %%
def lake(desc=None):
    """Slippery FrozenLake on ``MAP`` or on the map ``desc`` (a list of strings)."""
    if desc is None:
        return gym.make("FrozenLake-v1", map_name=MAP, is_slippery=True)
    return gym.make("FrozenLake-v1", desc=desc, is_slippery=True)


def lake_features(env):
    """``{name: (S, F)}``: "tiles, row, col" (the tile, its row and column) and the tiles alone."""
    X = gymnasium_features(env)  # (S, 6): the S/F/H/G one-hot, the row and column in [0, 1]
    return {"tiles, row, col": X, "tiles": X[:, :4]}


def evd(mdp, r_true, reward):
    """Greedy EVD from ``mdp.start`` (0: as good as the true reward)."""
    return float(dp.expected_value_difference(mdp, r_true, reward))


def rounded(df, digits):
    """``df.round(digits)`` for display, a rounded -1e-12 shown as 0 rather than -0."""
    return df.round(digits).apply(lambda c: c + 0.0 if c.dtype.kind == "f" else c)


env = lake()
mdp = TabularMDP.from_gymnasium(env, discount=0.99)
r_true = gymnasium_reward(env)
S, A = mdp.num_states, mdp.num_actions
n = int(np.sqrt(S))
features = lake_features(env)
zero = evd(mdp, r_true, np.zeros(S))
print(mdp, "map:", *[b"".join(row).decode() for row in env.unwrapped.desc], sep="\n  ")
print(f"start: state {int(np.argmax(mdp.start))} with probability {float(mdp.start.max()):.0f}; "
      f"r_true {r_true.shape}, nonzero at (s, a) = {[tuple(map(int, x)) for x in np.argwhere(r_true)]}")  # fmt: skip
print(f"zero reward: EVD {zero:.4f}")
for name, X in features.items():
    settings = dp.experiments.recommended_options("dgpirl", X)
    settings.pop("model")  # the model function itself
    print(f"features {name!r} {X.shape}: dgpirl's settings {settings}")

# %% [markdown]
# ## The expert, and its logs
#
# The expert is the soft-optimal policy of the environment's reward times a
# scale (its inverse temperature). Before fitting anything, a look at what the
# expert's logs hold: the expected discounted return of the expert's policy from
# the start (`dp.policy_return`) beside the optimal policy's, and how many of
# `NUM_EPISODES` episodes recorded through `env.step` reach the goal.

# %%
v_opt = float(dp.policy_return(mdp, dp.value_iteration(mdp, r_true).policy, r_true))
experts, logs = {}, {}
for scale in (10.0, 100.0):
    experts[scale] = np.asarray(dp.soft_value_iteration(mdp, scale * r_true).policy)
    logs[scale] = record(env, experts[scale], NUM_EPISODES, max_steps=MAX_STEPS, seed=0)
pd.DataFrame([{
    "scale": scale,
    "expert's return": float(dp.policy_return(mdp, experts[scale], r_true)),
    "optimal return": v_opt,
    "mean largest action probability": experts[scale].max(1).mean(),
    "episodes reaching G": int(sum(r.sum() for r in ep.rewards)),
    "steps logged": sum(len(s) for s in ep.states),
} for scale, ep in logs.items()]).set_index("scale").round(4)  # fmt: skip

# %% [markdown]
# At scale 10 the soft-optimal policy is close to uniform: its largest action
# probability averages 0.27 (a uniform policy's is 0.25), its expected return
# is 0.0025 against the optimal 0.4146, and none of its 64 episodes reaches the
# goal. At scale 100 the return is 0.1233 and 14 of 64 episodes reach the goal.
# We keep the expert of scale 100 (scale 10 comes back below), and look at its
# logs. `record` returns `Episodes`: per episode the states, the
# actions taken in them, the next states the environment moved to, the rewards,
# and whether the episode ended in a terminal state (else the time limit cut
# it). The state an episode ends in is a next state only: no action is taken
# there, so it is not a demonstrated step. `Demonstrations.from_episodes` takes
# the ragged per-episode lists as they come and pads them to the longest,
# keeping each episode's length (`record` has built the same demonstrations as
# `.demonstrations`).

# %%
ep = logs[100.0]
demos = Demonstrations.from_episodes(ep.states, ep.actions)
assert np.array_equal(demos.as_array(), ep.demonstrations.as_array())
tile = env.unwrapped.desc.reshape(-1)
ends = np.array([tile[s[-1]].decode() for s in ep.next_states])
lengths = np.asarray(demos.lengths)
print(ep, demos, sep="\n")
print(f"episode lengths: min {lengths.min()}, median {np.median(lengths):.0f}, max {lengths.max()}; "
      f"ended at G {int((ends == 'G').sum())}, in a hole {int((ends == 'H').sum())}, "
      f"cut by the time limit {int((~ep.terminated).sum())}")  # fmt: skip
pd.DataFrame({
    "steps": lengths[:8],
    "ends on": ends[:8],
    "terminated": ep.terminated[:8],
    "return": [float(r.sum()) for r in ep.rewards[:8]],
    "first states": [" ".join(map(str, s[:6])) + (" ..." if len(s) > 6 else "") for s in ep.states[:8]],
}).rename_axis("episode")  # fmt: skip

# %% [markdown]
# ## Every method on the logs, with the true model
#
# Each fit runs through `run_method` at its recommended settings. After every
# fit `run_method` checks, without the true reward, whether the fit is probably
# not the answer, and warns with a `ConvergenceWarning` whose `check` says
# which test fired:
#
# * `"loss"`: the loss was still clearly falling when the steps ran out (the
#   probabilistic methods only); more `steps=`;
# * `"agreement"`: the learned reward's greedy policy takes the demonstrated
#   action no more often than a uniformly random policy would (the table's
#   *agreement* column is that fraction, over the steps where the greedy choice
#   matters, next to chance's);
# * `"reach"`: the greedy policy reaches none of the absorbing states the
#   demonstrations end in more often than a random policy; on a stochastic MDP
#   such as this slippery lake only the ends the demonstrations reach at least
#   twice as often as a random policy would count (a hole is partly an
#   accident). A recorded episode stops at its terminal state, which is not a
#   demonstrated step, so the fits below get the episodes themselves
#   (`run_method(method, X, mdp, ep)`), whose `ends` the check reads.
#
# The helper below records them into the table's *warnings* column and keeps
# one message of each kind to print.

# %%
messages = {}  # check -> the first message of that kind


def fit(method, X, mdp, demos, **options):
    """``run_method`` with the checks it warned of, and its wall-clock seconds."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ConvergenceWarning)
        t0 = time.perf_counter()
        rm = run_method(method, X, mdp, demos, **OPTIONS.get(method, {}), **options)
        seconds = time.perf_counter() - t0
    checks = []
    for w in caught:
        if issubclass(w.category, ConvergenceWarning):
            checks.append(w.message.check)
            messages.setdefault(w.message.check, str(w.message))
        else:  # any other warning is shown as usual
            warnings.showwarning(w.message, w.category, w.filename, w.lineno)
    return rm, seconds, ", ".join(sorted(set(checks))) or "-"


fits, rows = {}, []
for name, X in features.items():
    for method in METHODS:
        rm, seconds, fired = fit(method, X, mdp, ep)  # the episodes: their ends too
        fits[name, method] = rm
        agree = policy_agreement(mdp, rm.reward, demos)
        rows.append({"features": name, "method": method, "EVD": evd(mdp, r_true, rm.reward),
                     "agreement": agree["agreement"], "chance": agree["chance"],
                     "seconds": seconds, "warnings": fired})  # fmt: skip
print(f"zero reward: EVD {zero:.4f}; {int(lengths.sum())} demonstrated steps")
table = pd.DataFrame(rows).set_index(["features", "method"])
rounded(table, {"EVD": 4, "agreement": 3, "chance": 3, "seconds": 1})

# %% [markdown]
# The same methods on the logs of the expert of scale 10, with the "tiles, row,
# col" features, for comparison (the scale-100 columns repeat the table above).

# %%
weak = logs[10.0].demonstrations
X = features["tiles, row, col"]
rows = []
for method in WEAK:
    rm, seconds, fired = fit(method, X, mdp, logs[10.0])
    agree = policy_agreement(mdp, rm.reward, weak)
    rows.append({"method": method, "EVD, scale 100": table.loc[("tiles, row, col", method), "EVD"],
                 "EVD, scale 10": evd(mdp, r_true, rm.reward), "agreement": agree["agreement"],
                 "chance": agree["chance"], "warnings, scale 100":
                 table.loc[("tiles, row, col", method), "warnings"], "warnings, scale 10": fired})  # fmt: skip
print(f"zero reward: EVD {zero:.4f}; {int(np.asarray(weak.lengths).sum())} demonstrated steps")
rounded(pd.DataFrame(rows).set_index("method"), 4)

# %% [markdown]
# ## The transition model learned from the same logs
#
# Without access to `env.unwrapped.P` the model has to come from the logs.
# `TabularMDP.from_transitions` counts the logged `(s, a, s')` transitions:
# a visited pair moves to each successor it was seen to reach, with Laplace
# smoothing over those successors (`prior=1`); a pair never tried stays put, so
# the holes and the goal, which episodes enter but never act in, come out
# absorbing. `start="empirical"` takes the start distribution from the
# episodes' first states.
#
# How far it is from the true model: the total-variation distance between the
# two next-state distributions of each state-action pair, over the pairs the
# logs visit and over all pairs of non-terminal states.

# %%
learned = TabularMDP.from_transitions(
    ep.states, ep.actions, ep.next_states, S, A, discount=0.99, start="empirical"
)
tv = 0.5 * np.abs(np.asarray(mdp.to_dense()) - np.asarray(learned.to_dense())).sum(-1)
counts = np.asarray(dp.state_action_counts(demos, S, A))
visited = counts > 0
terminal = np.isin(tile, [b"H", b"G"])
print(learned)
print(f"visited pairs: {int(visited.sum())} of {int((~terminal).sum()) * A} of non-terminal "
      f"states; visits per visited pair: median {np.median(counts[visited]):.0f}, "
      f"min {counts[visited].min():.0f}")  # fmt: skip
print(f"total-variation distance: mean {tv[visited].mean():.3f} (largest {tv[visited].max():.3f}) "
      f"over the visited pairs, mean {tv[~terminal].mean():.3f} over all non-terminal pairs")  # fmt: skip
policy = dp.value_iteration(learned, r_true).policy
print(f"the TRUE reward planned in the learned model, run in the true one: EVD "
      f"{v_opt - float(dp.policy_return(mdp, policy, r_true)):.4f}")  # fmt: skip
print(
    "the pairs the true reward pays on, their visits in the logs, and where the learned model "
    "moves them:"
)
for s, a in np.argwhere(r_true > 0):
    print(
        f"  (s={s}, a={a}): {counts[s, a]:.0f} visits, to {np.flatnonzero(learned.to_dense()[s, a])}"
    )

# %% [markdown]
# MaxEnt and DGP-IRL fitted with the learned model instead of the true one, on
# both feature sets; every learned reward is scored on the TRUE MDP.

# %%
rows = []
for name, X in features.items():
    for method in TWO:
        rm, seconds, fired = fit(method, X, learned, ep)
        rows.append({"features": name, "method": method,
                     "EVD, true model": table.loc[(name, method), "EVD"],
                     "EVD, learned model": evd(mdp, r_true, rm.reward),
                     "seconds": seconds, "warnings (learned model)": fired})  # fmt: skip
rounded(
    pd.DataFrame(rows).set_index(["features", "method"]),
    {"EVD, true model": 4, "EVD, learned model": 4, "seconds": 1},
)

# %% [markdown]
# Fitted with the learned model, every reward scores within 0.008 of the
# truth on the TRUE MDP (EVD 0.0002 to 0.0080, the zero reward's 0.4146), as
# against 0 to 0.0075 with the true model, although the learned model
# itself is 0.211 in total variation from the true one on the visited pairs
# and, used to plan the true reward, loses 0.3232 of the optimal 0.4146.
#
# ## A state-action reward: slippery CliffWalking
#
# On CliffWalking (4 × 12 cells) every step costs 1, and a step into the cliff
# along the bottom row costs 100 and puts the agent back at the start, bottom
# left; the episode ends at the goal, bottom right. With `is_slippery=True` a
# move goes the intended way or to either side of it, 1/3 each. The cost of
# the cliff belongs to the step, not to a state it leads to: a fall lands on
# the start, where a step into a wall lands too. A state reward r(s) sees only
# where a step leads; an (S, A) reward sees the step. So the same methods twice
# on the same logs: with state features (the state's one-hot, S × S) and with
# state-action features (the state's one-hot next to the action's,
# S × A × (S + A)), for which every method learns an (S, A) reward. The expert
# is the soft-optimal policy of 10 × the environment's reward (whose rewards
# are a hundred times FrozenLake's).

# %%
cliff = gym.make("CliffWalking-v1", is_slippery=True)
c_mdp = TabularMDP.from_gymnasium(cliff, discount=0.99)
c_true = gymnasium_reward(cliff)
c_S, c_A = c_mdp.num_states, c_mdp.num_actions
c_expert = np.asarray(dp.soft_value_iteration(c_mdp, 10.0 * c_true).policy)
c_ep = record(cliff, c_expert, NUM_EPISODES, max_steps=MAX_STEPS, seed=0)
c_zero = evd(c_mdp, c_true, np.zeros(c_S))
c_lengths = np.asarray(c_ep.demonstrations.lengths)
print(c_mdp, c_ep, sep="\n")
print(f"episode lengths {c_lengths.min()} to {c_lengths.max()}; {int(c_ep.terminated.sum())} "
      f"reached the goal; falls into the cliff: "
      f"{int(sum((r == -100).sum() for r in c_ep.rewards))}")  # fmt: skip
state_features = gymnasium_features(cliff, "onehot")  # np.eye(c_S)
sa_features = state_action_features(state_features, c_A)  # (S, A, S + A)
rows, c_fits = [], {}
for kind, X in (("state", state_features), ("state-action", sa_features)):
    for method in TWO:
        rm, seconds, fired = fit(method, X, c_mdp, c_ep)
        c_fits[kind, method] = rm
        rows.append({"features": f"{kind} {X.shape}", "method": method,
                     "reward": str(rm.reward.shape), "EVD": evd(c_mdp, c_true, rm.reward),
                     "seconds": seconds, "warnings": fired})  # fmt: skip
print(f"zero reward: EVD {c_zero:.2f}")
rounded(pd.DataFrame(rows).set_index(["features", "method"]), {"EVD": 2, "seconds": 1})

# %% [markdown]
# What the two actions at the start look like to each kind of reward, and the
# greedy policy of each reward (the policy EVD scores) on the grid, top row at
# the top: ↑ → ↓ ← for CliffWalking's actions 0 to 3, C the cliff, G the goal.

# %%
c_start = int(np.argmax(c_mdp.start))
P = np.asarray(c_mdp.to_dense())
for a, name in ((0, "up"), (3, "left")):
    print(f"start (state {c_start}), {name}: next states {np.flatnonzero(P[c_start, a])} with "
          f"probabilities {P[c_start, a][P[c_start, a] > 0].round(3)}, "
          f"expected reward {c_true[c_start, a]:.1f}")  # fmt: skip
c_rows, c_cols = cliff.unwrapped.shape
grids = {"truth": c_true, **{f"{k} {m}": rm.reward for (k, m), rm in c_fits.items()}}
for label, reward in grids.items():
    greedy = np.asarray(dp.value_iteration(c_mdp, reward).policy).argmax(1)
    grid = np.array(list("↑→↓←"))[greedy].reshape(c_rows, c_cols)
    grid[-1, 1:-1], grid[-1, -1] = "C", "G"  # the cliff, the goal
    grids[label] = grid
width = max(map(len, grids)) + 2
print("", *[label.ljust(width) for label in grids], sep="  ")
for r in range(c_rows):
    print("", *["".join(g[r]).ljust(width) for g in grids.values()], sep="  ")

# %% [markdown]
# ## What the warnings said
#
# One message of each kind of check that fired in this notebook, as
# `run_method` wrote it (each names what to try):

# %%
for check, message in messages.items():
    print(f"[{check}] {message}\n")
if not messages:
    print("no check fired")

# %% [markdown]
# ## Transfer to new maps
#
# Both feature sets are computed from a map, so a reward learned on the
# training map predicts one for any other: `rm.predict(new_features)`. Here
# `NUM_MAPS` random maps (`generate_random_map(p=0.8, seed=k)`: a cell frozen
# with probability 0.8, a path from S to G guaranteed), each scored by the EVD
# of the predicted reward on that map's own MDP, next to the zero reward's.

# %%
new_maps = [lake(generate_random_map(size=n, p=0.8, seed=k)) for k in range(NUM_MAPS)]
rows = [{"features": "-", "method": "zero reward",
         **{f"map {k}": evd(TabularMDP.from_gymnasium(e), gymnasium_reward(e), np.zeros(S))
            for k, e in enumerate(new_maps)}}]  # fmt: skip
for (name, method), rm in fits.items():
    row = {"features": name, "method": method}
    for k, e in enumerate(new_maps):
        reward = rm.predict(lake_features(e)[name])
        row[f"map {k}"] = evd(TabularMDP.from_gymnasium(e), gymnasium_reward(e), reward)
    rows.append(row)
transfer = pd.DataFrame(rows).set_index(["features", "method"])
transfer["mean"] = transfer.mean(axis=1)
rounded(transfer, 3)

# %% [markdown]
# ## The learned rewards on the map
#
# Each panel is one reward on the 8×8 grid (the 4×4 one in the quick run),
# drawn by `dp.plotting.plot_reward` on a grid of our own, an object with the
# map's `shape` and `origin="upper"`, so that the map's top row is at the top
# as gymnasium renders it; the holes and the goal are lettered. The true
# reward is drawn by its largest value over actions (`actions="max"` on the
# (S, A) truth): it pays only on the cells next to the goal. A reward is fixed
# only up to a shift and, for the greedy planner, a scale, so every panel has
# its own colour scale, lighter higher.


# %%
grid = types.SimpleNamespace(shape=(n, n), origin="upper")  # the map, row 0 at the top
panels = {"truth (max over actions)": r_true}
panels.update({f"{method}\n{name}": rm.reward for (name, method), rm in fits.items()})
ncols = 1 + len(METHODS)
fig = Figure(figsize=(2.1 * ncols, 2.4 * len(features)), layout="constrained")
axes = fig.subplots(len(features), ncols, squeeze=False)
axes[1, 0].set_visible(False)
for ax, (label, r) in zip([axes[0, 0], *axes[:, 1:].ravel()], panels.items(), strict=True):
    dp.plotting.plot_reward(grid, r, ax=ax, title=label, colorbar=False, actions="max")
    ax.title.set_fontsize("small")
    for s in np.flatnonzero(np.isin(tile, [b"H", b"G"])):
        ax.text(s % n, s // n, tile[s].decode(), ha="center", va="center", color="tab:red")
fig

# %% [markdown]
# Where each reward is largest, and the goal's rank among the states (1: the
# goal has the largest reward).

# %%
goal = int(np.flatnonzero(tile == b"G")[0])
panels["truth (max over actions)"] = r_true.max(1)  # (S,): the reward drawn above
pd.DataFrame([{"reward": label.replace("\n", ", "),
               "largest on": f"{tile[np.argmax(r)].decode()} (state {np.argmax(r)})",
               "goal's rank": int((np.asarray(r) > r[goal]).sum()) + 1}
              for label, r in panels.items()]).set_index("reward")  # fmt: skip

# %% [markdown]
# ## What this run shows
#
# One map, one set of logs, one seed per fit; what the outputs above show:
#
# * **The logs.** The expert of scale 10 is close to uniform on slippery
#   FrozenLake: none of its 64 episodes reaches the goal, and no method learns
#   from them (EVD 0.4060 to 0.4146, the zero reward's 0.4146). The expert of scale 100
#   reaches the goal in 14 of 64 episodes; the others end in a hole (44) or at
#   the 100-step limit (6), from 5 to 100 steps long (median 40), 2833
#   demonstrated steps in all, which `from_episodes` pads to 100.
# * **Which methods learned, with the true model.** MaxEnt, GPIRL and DGP-IRL
#   score EVD 0.0000 on both feature sets, DGP-IRL 0.0075 on "tiles, row, col",
#   against 0.4146 for the zero reward; their rewards are largest on the goal.
#   The baselines, which start the learner where the MDP starts, learn less:
#   on "tiles, row, col" MMP scores 0.1200, LEARCH 0.3632 and MWAL 0.4008, all
#   three with their rewards largest on the goal; on the tiles alone MWAL
#   scores 0.1869 (its reward largest on the start, the goal 2nd), LEARCH
#   0.4138 (a hole level with the goal) and MMP the zero reward's 0.4146 (the
#   goal 53rd of 64 states). The tiles alone, where DGP-IRL uses the authors'
#   structure for binary features, score as "tiles, row, col" does for MaxEnt
#   and GPIRL, a little better for DGP-IRL (0.0000 against 0.0075) and MWAL,
#   worse for MMP and LEARCH.
# * **Which warned.** On FrozenLake two checks fired, both on fits with the
#   tiles that score about the zero reward's EVD. `reach` on MMP (EVD 0.4146)
#   and LEARCH (0.4138): the 14 episodes that end on the goal end there by
#   choice (more than twice as often as a random policy would), and neither
#   reward's greedy policy reaches it more often than a random one (MMP's
#   message above: probability 0.000 against 0.002). `agreement` on LEARCH
#   too: its greedy policy takes the demonstrated action 0.249 of the time
#   against chance's 0.286, and on its fit of the scale-10 logs (0.2450
#   against 0.2504), whose episodes never reach the goal, so `reach` has no
#   end to test there. The other fits' policies agree more often than chance,
#   the other scale-10 fits by at most 0.02, so MWAL on "tiles, row, col"
#   (0.350 against 0.250, EVD 0.4008) passes although it scores about the
#   zero reward's EVD. The other warnings are `loss` on MaxEnt's two
#   CliffWalking fits, its loss still falling at 300 steps (its state-feature
#   fit scores 97.06, its state-action fit 0.00), and on DGP-IRL's
#   state-action fit there, which scores 0.00 too. So the checks catch some
#   failed fits, not all, and a look at the learned reward itself (its EVD
#   where a truth is known, its map) is still needed.
# * **Learned against true transitions.** The logs try 155 of the 212
#   state-action pairs of non-terminal states; the learned model is 0.211 from
#   the true one in total variation on those (0.392 over all pairs, where an
#   untried pair stays put). MaxEnt and DGP-IRL fitted with it score EVD
#   0.0002 to 0.0080 on the true MDP, against 0 to 0.0075 with the true model.
#   The true reward planned in the learned model does far worse (0.3232): five
#   of the six pairs it pays on were never tried, and the learned model keeps
#   the agent in place there.
# * **The state-action case.** On slippery CliffWalking, moving up and moving
#   left at the start lead to the same states with the same probabilities but
#   cost 34.0 and 1.0 on average. Both state rewards' greedy policies take up
#   there, the truth's and both state-action rewards' take left. With state
#   features MaxEnt and DGP-IRL score 97.06, with state-action features both
#   0.00, their greedy policies the truth's on every cell, against 150.71 for
#   the zero reward. None of the expert's 64 episodes falls into the cliff; 58
#   reach the goal.
# * **Transfer.** On 8 new maps (zero reward: 0.056 to 0.552, mean 0.299)
#   MaxEnt and GPIRL score 0.000 on every map with both feature sets, DGP-IRL
#   at most 0.005; on "tiles, row, col" MMP scores 0.116 on average, LEARCH
#   0.249 and MWAL the zero reward's EVD on every map; on the tiles MMP and
#   LEARCH score the zero reward's (mean 0.299), MWAL 0.061 on average.
