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
# # The latent space: the paper's Figure 5 on binary world
#
# Why a deep GP? In binary world the reward depends on the *number* of blue cells
# around a state, a function the input features encode only in a tangled way. This
# notebook fits DGP-IRL with a two-dimensional latent layer and draws the states
# twice: in (two dimensions of) the input space, and in the learned latent space D̃,
# coloured by the true reward. In the inputs the reward classes are mixed; in the
# latent space the +5 states separate from the rest. Then it asks the same question
# of GPIRL, whose GP works on the inputs directly.
#
# Float64 first, as in notebook 01 (the library never switches it itself). `DGPIRL_SMALL=1` runs everything on tiny worlds with few steps (the tests do); the stored outputs are the full run's.

# %%
import functools
import os
import time
import warnings

warnings.filterwarnings("ignore", message="IProgress not found")  # tqdm, no ipywidgets

SMALL = os.environ.get("DGPIRL_SMALL") == "1"  # a quick run on tiny worlds (the tests)

import jax

jax.config.update("jax_enable_x64", True)

import matplotlib as mpl
import matplotlib.pyplot as plt
import numpy as np
import optax
import pandas as pd

import dgpirl_ppl as dp
from dgpirl_ppl.experiments import run_method
from dgpirl_ppl.inference import PaperBound, PaperGuide, fit, point_values, predict_reward

# %matplotlib inline
# %config InlineBackend.figure_format = "png"
mpl.rcParams["figure.dpi"] = 72

SIZE = 8 if SMALL else 16
NUM_DEMOS = 32 if SMALL else 64
STEPS = 60 if SMALL else 800
NUM_TRANSFER = 1 if SMALL else 3  # fresh binary worlds for the transfer EVD
print("quick run (DGPIRL_SMALL=1)" if SMALL else "full run")

# %% [markdown]
# ## Binary world
#
# An n×n grid (object world's dynamics: five actions, intended move with
# probability 0.7, discount 0.9) in which each cell is blue or red with probability
# ½. A state's features are the colours of the nine cells of its 3×3 neighbourhood
# (1 = blue; 0 outside the grid). The reward (×5) is +1 where exactly four of the
# nine are blue, −1 where exactly five are, 0 otherwise.

# %%
world = dp.worlds.binaryworld(size=SIZE, seed=0)
X, mdp = world.features, world.mdp
blue = X.sum(axis=1).astype(int)
print(world)
print(pd.crosstab(pd.Series(blue, name="blue cells"), pd.Series(world.reward, name="reward")).T)
dp.plotting.plot_reward(world, title="true reward").figure

# %% [markdown]
# The reward is a function of one number, the blue count c = Σ_j x_j, but not a
# monotone one: +5 at c = 4, −5 at c = 5, 0 on both sides. Two states whose
# neighbourhoods differ in a single cell sit at the smallest possible distance in
# feature space yet have counts one apart, which is often the difference between
# +5 and −5; and two states with the same count can differ in up to eight cells.
# A GP with a stationary kernel on X (GPIRL) correlates states by that Hamming
# distance, so it has to learn the reward of each neighbourhood pattern more or less
# separately.
#
# ## Fitting DGP-IRL with a 2-D latent layer
#
# `layers=(2,)`: one latent layer of width m₁ = 2, so D̃ can be drawn directly (for
# a wider layer, project D̃ onto its first two principal components, as
# `dgpirl-ppl`'s Figure-5 command does).

# %%
demos = world.sample_demonstrations(jax.random.PRNGKey(0), num=NUM_DEMOS, length=8)
result = fit(
    dp.models.dgpirl,
    PaperGuide(dp.models.dgpirl),
    X,
    mdp,
    demos,
    steps=STEPS,
    optimizer=optax.adam(0.05),
    loss=PaperBound(),
    progress=False,
    layers=(2,),
)
reward = predict_reward(result, X, mdp)
print(result)
print(f"training EVD {float(dp.expected_value_difference(mdp, world.reward, reward)):.2f}")

# %% [markdown]
# (`converged=False`: the fit ran its fixed number of steps, with no `tol=` to
# stop it early; it is not a failure.) `point_values` returns the guide's point estimate of every latent site on the
# world it is given, here the training world: ṽ, f̃ and D̃ = A ṽ (the paper's
# q(D)), an (S, 2) array. For the input space we take the first two principal
# components of the nine binary features, with a little jitter, since the binary
# features put many states on the same point.

# %%
values = point_values(result)  # the guide's point values on the training world
D = np.asarray(values["D"])

centred = X - X.mean(axis=0)
_, sv, vt = np.linalg.svd(centred, full_matrices=False)
pcs = centred @ vt[:2].T
share = sv[:2] ** 2 / np.sum(sv**2)
jittered = pcs + 0.06 * np.random.default_rng(0).uniform(-1, 1, pcs.shape)

dp.plotting.plot_latent(
    jittered,
    D,
    world.reward,
    input_labels=[f"X: PC {i + 1} ({100 * s:.0f}%)" for i, s in enumerate(share)],
    latent_labels=["D̃₁", "D̃₂"],
)

# %% [markdown]
# On the left the three reward levels are interleaved everywhere: no smooth
# function of these coordinates (nor of the nine features themselves) separates
# them. On the right, D̃ is close to one-dimensional: nearly every state lies on
# one line, and one state (a +5 state) lies far off it. Along the line the +5
# states gather at the upper-left end, apart from everything else. The −5 states
# are not set apart as cleanly: they lie towards the other end, overlapping the 0
# states there. The latent layer has found one direction that says, above all,
# "this is a +5 state", and the reward GP on top reads the reward off it.
#
# Coloured by the blue count instead, D̃ is not a function of the count: only the
# count-4 states (the +5 ones) have a place of their own (D̃₁ ≈ −0.27 in the box
# plot), the count-5 states sit a little above 0, and the other counts overlap
# around 0.

# %%
fig, axes = plt.subplots(1, 2, figsize=(8.6, 3.6), layout="constrained")
sc = axes[0].scatter(D[:, 0], D[:, 1], c=blue, cmap="viridis", s=14)
fig.colorbar(sc, ax=axes[0], label="blue cells")
axes[0].set_xlabel("D̃₁")
axes[0].set_ylabel("D̃₂")
counts = np.unique(blue)
axes[1].boxplot([D[blue == c, 0] for c in counts], positions=counts, widths=0.6)
axes[1].set_xlabel("blue cells")
axes[1].set_ylabel("D̃₁")
plt.show()


# %% [markdown]
# A number for "separates": leave-one-out 5-nearest-neighbour accuracy of the
# reward class, by Euclidean distance in each representation. Predicting the
# majority class (0) everywhere scores the share of zero-reward states.


# %%
def knn_accuracy(Z, labels, k=5):
    d = np.sum((Z[:, None, :] - Z[None, :, :]) ** 2, axis=-1)
    np.fill_diagonal(d, np.inf)
    nearest = np.argsort(d, axis=1, kind="stable")[:, :k]
    votes = [np.unique(labels[i], return_counts=True) for i in nearest]
    predicted = np.array([values[np.argmax(c)] for values, c in votes])
    return float(np.mean(predicted == labels))


accuracy = {
    "majority class": float(np.mean(world.reward == 0)),
    "X (9 binary features)": knn_accuracy(X, world.reward),
    "X, first 2 PCs": knn_accuracy(pcs, world.reward),
    "D̃ (2 latent dims)": knn_accuracy(D, world.reward),
}
pd.Series(accuracy, name="5-NN accuracy").round(3)

# %% [markdown]
# Nearest neighbours on the nine raw features do *worse* than always guessing 0.
# That is the reward's structure, not a bug: squared Euclidean distance between
# binary features is the Hamming distance, and a state's closest neighbours differ
# from it in one or two cells, so their blue count is one or two away -- and for
# every rewarded count that means another reward (the neighbours of a count-4 state,
# +5, have counts 3 and 5: rewards 0 and −5; those of a count-5 state, −5, have
# counts 4 and 6: +5 and 0). The share of each state's five nearest neighbours
# that have its own reward:

# %%
reward_class = np.sign(world.reward).astype(int)
d_hamming = (X[:, None, :] != X[None, :, :]).sum(-1)
np.fill_diagonal(d_hamming, X.shape[1] + 1)
nearest = np.argsort(d_hamming, axis=1, kind="stable")[:, :5]
same = (reward_class[nearest] == reward_class[:, None]).mean(axis=1)
pd.Series(
    {f"reward {5 * c:+d}": same[reward_class == c].mean() for c in (-1, 0, 1)},
    name="5 nearest neighbours with the same reward",
).round(3)

# %% [markdown]
# ## Against GPIRL
#
# The "why a deep GP?" question, answered by a fit: GPIRL puts its GP on X
# directly (the toolkit's objective and restart scheme, `run_method("gpirl")`),
# with the same demonstrations. Both are scored by EVD on the training world and,
# with no demonstrations there, on fresh binary worlds.

# %%
transfer = dp.worlds.transfer_worlds(
    functools.partial(dp.worlds.binaryworld, size=SIZE), base_seed=0, count=NUM_TRANSFER
)


def evd(w, r):
    return float(dp.expected_value_difference(w.mdp, w.reward, r))


small = {"steps": 30, "restarts": 2} if SMALL else {}  # otherwise the recommended settings
gpirl = run_method("gpirl", X, mdp, demos, seed=0, **small)
rows = {
    "DGP-IRL, layers=(2,)": (
        evd(world, reward),
        np.mean([evd(w, predict_reward(result, w.features)) for w in transfer]),
    ),
    "GPIRL": (
        evd(world, gpirl.reward),
        np.mean([evd(w, gpirl.predict(w.features)) for w in transfer]),
    ),
    "constant reward": (
        evd(world, np.zeros(world.num_states)),
        np.mean([evd(w, np.zeros(w.num_states)) for w in transfer]),
    ),
}
pd.DataFrame.from_dict(rows, orient="index", columns=["training EVD", "transfer EVD"]).round(2)

# %% [markdown]
# DGP-IRL is the better of the two here, a little on the training world (EVD 1.53
# against GPIRL's 1.79) and clearly on the fresh worlds (7.0 against 9.3, where a
# constant reward scores about 29). Why the latent layer helps: D̃ = K_XW K_WW⁻¹ ṽ
# is itself a GP of X, trained through the IRL likelihood, so it is free to bend
# the input space and map neighbourhood patterns that affect the expert alike to
# nearby latent points -- here, the count-4 patterns to one end of the line. The
# reward GP then works in a space where "near" means "similarly rewarded", while
# GPIRL's kernel on X correlates states by Hamming distance, which, as the
# nearest-neighbour table shows, mostly pairs a rewarded state with states of
# another reward. This is one fit on one world. Over the seeds of
# `bench/reproduce.py` (REPRODUCTION.md, binary world 16×16 with 64
# demonstrations), where `run_method("dgpirl")` fits binary features with the
# authors' `layers=(6,)` and the reward GP on D alone, DGP-IRL's mean training EVD
# is 1.49 against GPIRL's 1.79 and its transfer 6.0 against 7.6.
