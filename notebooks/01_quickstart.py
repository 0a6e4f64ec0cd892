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
# # Quickstart: DGP-IRL on object world
#
# The whole loop once: build an object world, sample demonstrations from an expert,
# fit the DGP-IRL reward model (Jin, Damianou, Abbeel & Spanos, UAI 2017) with the
# paper's variational family and its exact lower bound, compare the learned reward
# with the true one, score it by expected value difference (EVD) on the training
# world and on fresh transfer worlds, and put it next to MaxEnt IRL and GPIRL.
#
# We switch JAX to float64 first. That is a choice for your own session: the GP algebra (Cholesky factors of kernel matrices with a jitter of 1e-6 of the kernel variance) is reliable in float64, and the library never flips this global switch behind your back. `DGPIRL_SMALL=1` in the environment runs everything on tiny worlds with few steps (the test suite does this); the stored outputs come from the full run.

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

# %matplotlib inline
# %config InlineBackend.figure_format = "png"
mpl.rcParams["figure.dpi"] = 72

SIZE = 8 if SMALL else 16  # grid side n: S = n * n states
NUM_DEMOS = 16 if SMALL else 32  # demonstrations of 8 steps
STEPS = 60 if SMALL else 500  # optimisation steps per fit
NUM_TRANSFER = 1 if SMALL else 3  # fresh worlds for the transfer EVD
print("quick run (DGPIRL_SMALL=1)" if SMALL else "full run")

# %% [markdown]
# ## The world
#
# Object world (Levine, Popović & Koltun 2011): an n×n grid with five actions
# (stay, four moves); the intended move happens with probability 0.7, otherwise one
# of the other four; discount 0.9. About 5% of the cells hold an object with one of
# two primary colours and one of two secondary colours. A state's features are its
# four Euclidean distances to the nearest object of each colour. The true reward
# (×5) is +1 within distance 3 of primary colour 1 *and* distance 2 of primary
# colour 2, −2 within distance 3 of primary colour 1 otherwise, 0 elsewhere: a
# logical combination of thresholds, which no linear function of the distances
# represents.

# %%
world = dp.worlds.objectworld(size=SIZE, seed=0)
print(world)
dp.plotting.plot_reward(world, title="true reward").figure

# %% [markdown]
# Grey levels are the reward (white high, black low); each object is a dot with its
# primary colour outside (blue = 1, red = 2) and its secondary colour inside.
#
# ## Demonstrations
#
# The expert acts with the MaxEnt soft-optimal policy of the true reward,
# π(a|s) = exp(Q(s,a) − V(s)) from soft value iteration, through the noisy
# dynamics, from uniformly random start states. `world.sample_demonstrations`
# returns a `Demonstrations` container of (N, T) state and action arrays.

# %%
demos = world.sample_demonstrations(jax.random.PRNGKey(0), num=NUM_DEMOS, length=8)
print(demos)
visits = np.bincount(np.asarray(demos.states).ravel(), minlength=world.num_states)
print(f"{(visits > 0).sum()} of {world.num_states} states visited at least once")

# %% [markdown]
# ## The short way
#
# `run_method` fits any method at its recommended settings and returns a
# `RewardModel`: the learned reward on the training states, `predict` for new
# ones, the seconds, and the fit itself. One line gives DGP-IRL's reward:

# %%
rm = dp.experiments.run_method("dgpirl", world.features, world.mdp, demos, steps=STEPS)
evd = float(dp.expected_value_difference(world.mdp, world.reward, rm.reward))
print(f"DGP-IRL by run_method: training EVD {evd:.2f}, {rm.seconds:.1f} s")
print(dp.experiments.recommended_options("dgpirl", world.features))

# %% [markdown]
# The rest of this notebook opens that line up: the model, the guide and the
# bound it uses, the fit written out with them, and what to read in the result.
#
# ## Model, guide and bound
#
# `dp.models.dgpirl` is a NumPyro program (the paper's eq. 5). With one latent
# layer of width m₁ (`layers=(m1,)`) its sites are
#
# | site | shape | distribution |
# |---|---|---|
# | `V` | (m₁, K) | rows v^m ~ N(0, K_WW) at K inducing states W (a subset of the features) |
# | `B` | (S, m₁) | b^m ~ N(A v^m, Σ_B), A = K_XW K_WW⁻¹, Σ_B the FITC diagonal |
# | `D` | (S, m₁) | D = B + N(0, λ⁻¹ I): the states' latent representation |
# | `f` | (K,) | f ~ N(0, K_ZZ) at learned inducing inputs Z in the latent space |
# | `reward` | (S,) | deterministic, r = K_DZ K_ZZ⁻¹ f |
# | `demos` | (N, T, 2) | MaxEnt-IRL likelihood, one trajectory per event |
#
# We fit the library's recommended setting (what `run_method("dgpirl")` uses):
# `layers=(2,)` and `input_connected=True`, which hands the reward GP the
# features next to the latent layer, [D, X], so Z lives in those m₁ + 4
# dimensions. The reward can then use a raw distance where the two latent
# dimensions blur it.
#
# `PaperGuide` is the paper's variational family (eq. 7): q(f) = δ(f̃),
# q(v^m) = N(ṽ^m, G), q(B) = p(B | V, X), q(D) = δ(A Ṽ), with
# G = (K_WW⁻¹ + λ AᵀA)⁻¹ in closed form. Under it `PaperBound` is the exact,
# deterministic objective
#
# $$
# \mathcal L = \log p(\mathcal M \mid r(A\tilde V, \tilde f)) + \log N(\tilde f \mid 0, K_{ZZ})
# - \sum_m \mathrm{KL}\big(N(\tilde v^m, G) \,\|\, N(0, K_{WW})\big)
# - \tfrac{\lambda}{2} \sum_m \mathrm{tr}\big(\Sigma_B + A G A^\top\big)
# - \tfrac{S m_1}{2} \log \tfrac{2\pi}{\lambda},
# $$
#
# and `fit` minimises −𝓛 with Adam. As in the authors' code, the kernel
# hyperparameters, W and λ stay at data-driven values (frozen parameters); ṽ, f̃
# and Z are learned.

# %%
from dgpirl_ppl.inference import PaperBound, PaperGuide, fit, predict_reward

model = dp.models.dgpirl
result = fit(
    model,
    PaperGuide(model),
    world.features,
    world.mdp,
    demos,
    steps=STEPS,
    optimizer=optax.adam(0.05),
    loss=PaperBound(),
    progress=False,
    layers=(2,),
    input_connected=True,
)
print(result)
dp.plotting.plot_loss_trace(result, label="−bound").figure

# %% [markdown]
# The trace is −𝓛 at each step. `converged=False` in the line above says the
# fit ran its full 500 steps rather than stopping early: early stopping is off
# unless `fit(..., tol=...)` asks for it (the recommended settings are a fixed
# number of steps), so it is not a failure; `run_method` warns
# (`ConvergenceWarning`) when the loss is still clearly falling at the end. `result.params` holds the
# learned ṽ (`paper_V_loc`), f̃ (`paper_f_loc`) and Z, and the frozen data-driven
# constants (W, kernel defaults, λ), so the fit can be applied to other worlds.

# %%
{name: value.shape for name, value in result.params.items()}


# %% [markdown]
# ## The learned reward
#
# `predict_reward` runs the model at the guide's point values, D̃ = A ṽ and
# r = K_{D̃Z} K_ZZ⁻¹ f̃. IRL identifies a reward only up to transformations that
# leave the behaviour unchanged (a constant shift at least; the greedy planner used
# by EVD also ignores scale), so we standardise each reward before drawing it on a
# shared scale.


# %%
def standardise(r):
    r = np.asarray(r, dtype=float)
    return (r - r.mean()) / max(r.std(), 1e-12)


reward = predict_reward(result, world.features, world.mdp)
dp.plotting.plot_rewards(
    world, {"truth": standardise(world.reward), "DGP-IRL": standardise(reward)}
)

# %% [markdown]
# ## Expected value difference, training and transfer
#
# EVD = Σ_s D_π*(s) r(s) − Σ_s D_π̂(s) r(s): the true reward lost by acting greedily
# on the learned reward instead of the true one, with discounted state occupancies
# D from a uniform start (π* optimal for the truth, π̂ for the learned reward).
# 0 is perfect.
#
# *Transfer* applies the fitted model to fresh worlds, built with other seeds, that
# it has never seen demonstrations in: `predict_reward(result, new.features,
# new.mdp)` computes the paper's D* = K_{X*W} K_WW⁻¹ ṽ and r* = K_{D*Z} K_ZZ⁻¹ f̃ on
# the new states. This tests whether the model learned the reward as a function of
# the features rather than a map of the training grid.

# %%
evd_train = float(dp.expected_value_difference(world.mdp, world.reward, reward))
transfer = dp.worlds.transfer_worlds(
    functools.partial(dp.worlds.objectworld, size=SIZE), base_seed=0, count=NUM_TRANSFER
)
new_rewards = [predict_reward(result, w.features, w.mdp) for w in transfer]
evd_transfer = [
    float(dp.expected_value_difference(w.mdp, w.reward, r))
    for w, r in zip(transfer, new_rewards, strict=True)
]
print(f"training EVD {evd_train:.2f}; transfer EVD {np.round(evd_transfer, 2).tolist()}")
new = transfer[0]
dp.plotting.plot_rewards(
    new,
    {
        "transfer world: truth": standardise(new.reward),
        "DGP-IRL, no demonstrations": standardise(new_rewards[0]),
    },
)

# %% [markdown]
# ## Against MaxEnt and GPIRL
#
# `dp.experiments.run_method` fits any method with its recommended settings and
# returns the reward, a `predict` for new worlds and the wall time:
#
# * `"maxent"`: MaxEnt IRL, a linear reward r = Xw (MAP, Gaussian prior on w);
# * `"gpirl"`: GPIRL, a GP reward over the features, r = K_Xu K_uu⁻¹ u, fitted as the
#   original toolkit fits it (MAP over the inducing rewards u and the kernel
#   hyperparameters by the toolkit's L-BFGS, here from 10 random starts, twice
#   the toolkit's 5);
# * `"dgpirl"`: the fit above (the same settings: 500 steps of Adam at 0.05,
#   `layers=(2,)`, input-connected).
#
# Seconds include JAX compilation, which dominates on worlds this small.

# %%
from dgpirl_ppl.experiments import run_method


def evd(w, r):
    return float(dp.expected_value_difference(w.mdp, w.reward, r))


small = {"steps": STEPS} if SMALL else {}  # otherwise the recommended steps
rows = {"DGP-IRL": (evd_train, np.mean(evd_transfer), result.seconds)}
learned = {"truth": standardise(world.reward), "DGP-IRL": standardise(reward)}
for method, label in [("gpirl", "GPIRL"), ("maxent", "MaxEnt")]:
    rm = run_method(method, world.features, world.mdp, demos, seed=0, **small)
    learned[label] = standardise(rm.reward)
    on_transfer = [evd(w, rm.predict(w.features, w.mdp)) for w in transfer]
    rows[label] = (evd(world, rm.reward), np.mean(on_transfer), rm.seconds)
flat = [evd(w, np.zeros(w.num_states)) for w in [world, *transfer]]
rows["constant reward"] = (flat[0], np.mean(flat[1:]), 0.0)
columns = ["training EVD", "transfer EVD", "seconds"]
pd.DataFrame.from_dict(rows, orient="index", columns=columns).round(2)

# %%
dp.plotting.plot_rewards(world, learned, ncols=4)

# %% [markdown]
# What to look for: MaxEnt's linear reward can only tilt the map along the
# distances; it cannot carve out the "near colour 1 *and* near colour 2" region, so
# its EVD stays high. The GP models represent it; DGP-IRL learns a latent
# representation D in which the reward is simple (notebook 05 shows this on binary
# world). Here both GP models fit the training world well, DGP-IRL slightly better
# than GPIRL (1.67 against 2.11 training EVD, run_method's 1.67). Transfer is where one run says
# little: the EVD printed above moves by a factor of ten from one fresh world to
# the next (2.38 to 23.89), so although DGP-IRL's mean over the three is below
# GPIRL's (12.87 against 19.78), three worlds do not rank the two GP models. The
# protocol with restarts, several demonstration counts and fresh worlds per restart
# is `dgpirl-ppl sweep`; `REPRODUCTION.md` has its numbers, and every method beside
# the original MATLAB code on the original's own 32×32 runs.
#
# Next: `02_model_variants` (deeper stacks, input-connected layers, other kernels, a
# model of your own), `03_inference_schemes` (the same model under other guides,
# Laplace and NUTS), `04_posterior_diagnostics` (ArviZ), `05_latent_space` (the
# paper's Figure 5).
