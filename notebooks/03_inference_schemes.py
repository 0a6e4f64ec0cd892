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
# # One model, five inference schemes
#
# The DGP-IRL program is written once; the inference scheme is a separate choice.
# On a small object world we fit the same two-layer model with
#
# 1. the paper's guide `PaperGuide` and its exact bound `PaperBound` (SVI, Adam);
# 2. NumPyro's mean-field `AutoNormal` with the Monte-Carlo `Trace_ELBO`;
# 3. a Laplace approximation of every latent (`laplace`: MAP by L-BFGS, then the
#    inverse Hessian);
# 4. the library's fast posterior at the paper's fit (`laplace_posterior`, what
#    `run_method(..., posterior="auto")` gives);
# 5. NUTS at the same fit (`nuts_posterior`, `posterior="nuts"`), asymptotically
#    exact and so the reference once its own diagnostics (below) pass,
#
# and put the posterior mean and standard deviation of the reward side by side,
# with the wall time of each.
#
# Float64 first, as in notebook 01 (the library never switches it itself). `DGPIRL_SMALL=1` runs everything on tiny worlds with few steps (the tests do); the stored outputs are the full run's.

# %%
import os
import time
import warnings

warnings.filterwarnings("ignore", message="IProgress not found")  # tqdm, no ipywidgets

SMALL = os.environ.get("DGPIRL_SMALL") == "1"  # a quick run on tiny worlds (the tests)

import jax

jax.config.update("jax_enable_x64", True)

import arviz as az
import matplotlib as mpl
import matplotlib.pyplot as plt
import numpy as np
import optax
import pandas as pd
from numpyro.infer import Trace_ELBO
from numpyro.infer.autoguide import AutoNormal

import dgpirl_ppl as dp
from dgpirl_ppl.inference import (
    PaperBound,
    PaperGuide,
    fit,
    laplace,
    laplace_posterior,
    nuts_posterior,
    posterior_rewards,
    sample_posterior,
)

# %matplotlib inline
# %config InlineBackend.figure_format = "png"
mpl.rcParams["figure.dpi"] = 72

SIZE, SEED = (5, 22) if SMALL else (6, 6)  # a small world with all three reward levels
NUM_DEMOS = 8 if SMALL else 16
SVI_STEPS = 100 if SMALL else 2000  # Adam steps
LBFGS_STEPS = 100 if SMALL else 1000  # the most L-BFGS steps of Laplace's MAP fit
NUTS_WARMUP, NUTS_SAMPLES, NUTS_CHAINS = (30, 30, 2) if SMALL else (500, 500, 4)
NUM_DRAWS = 100 if SMALL else 800  # posterior draws from the approximations
print("quick run (DGPIRL_SMALL=1)" if SMALL else "full run")

# %% [markdown]
# NUTS needs a model small enough to sample: a 6×6 world (5×5 in the quick run),
# one latent layer of width 2, and a fixed inducing set of every second state, so
# that every scheme sees exactly the same program (with the default inducing
# choice, K depends on which states were demonstrated). The latent dimension is
# m₁K (V) + 2 S m₁ (B, D) + K (f): a few hundred.

# %%
world = dp.worlds.objectworld(size=SIZE, seed=SEED, placement_prob=0.1)
demos = world.sample_demonstrations(jax.random.PRNGKey(0), num=NUM_DEMOS, length=8)
X, mdp = world.features, world.mdp
model = dp.models.dgpirl
OPTIONS = dict(layers=(2,), inducing=np.arange(0, world.num_states, 2))  # not input-connected
K, m1 = len(OPTIONS["inducing"]), 2
print(world, demos, sep="\n")
print(f"latent dimension: {m1 * K + 2 * world.num_states * m1 + K}")
dp.plotting.plot_reward(world, title="true reward").figure

# %% [markdown]
# ## 1. The paper's guide and bound
#
# q(f) = δ(f̃), q(v^m) = N(ṽ^m, G) with the closed-form G, q(B) = p(B | V, X),
# q(D) = δ(A Ṽ). `PaperBound` evaluates the bound exactly (no sampling), so plain
# Adam converges smoothly. The reward r = K_{D̃Z} K_ZZ⁻¹ f̃ depends only on the two
# point masses: **draws from this guide all give the same reward**. Its
# uncertainty lives in q(V), which enters the bound through the KL and trace terms
# but never reaches r. The standard deviation below is therefore zero: the paper's
# family is a point estimator of the reward.

# %%
results = {}
t0 = time.perf_counter()
paper = fit(
    model, PaperGuide(model), X, mdp, demos,
    steps=SVI_STEPS, optimizer=optax.adam(0.05), loss=PaperBound(), progress=False,
    **OPTIONS,
)  # fmt: skip
draws = sample_posterior(paper, X, mdp, num_samples=NUM_DRAWS, seed=1)["reward"]
results["PaperGuide + PaperBound"] = (np.asarray(draws), time.perf_counter() - t0)
print(paper)

# %% [markdown]
# ## 2. AutoNormal with Trace_ELBO
#
# A mean-field Gaussian over every latent in the unconstrained space, V, B, D and f
# alike, fitted to the Monte-Carlo ELBO (one draw per step, so the loss is noisy and
# the learning rate lower). Because q(B) and q(D) are now free per-state Gaussians,
# uncertainty about D does reach the reward; mean-field families are known to
# underestimate posterior variance where latents are correlated, as B and D are.

# %%
t0 = time.perf_counter()
autonormal = fit(
    model, AutoNormal(model), X, mdp, demos,
    steps=SVI_STEPS, optimizer=optax.adam(0.02), loss=Trace_ELBO(), progress=False,
    **OPTIONS,
)  # fmt: skip
draws = sample_posterior(autonormal, X, mdp, num_samples=NUM_DRAWS, seed=1)["reward"]
results["AutoNormal + Trace_ELBO"] = (np.asarray(draws), time.perf_counter() - t0)
print(autonormal)
dp.plotting.plot_loss_trace(autonormal, label="−ELBO").figure

# %% [markdown]
# ## 3. Laplace
#
# `laplace` finds the MAP point of all latents (`AutoLaplaceApproximation`, whose
# loss is deterministic, so L-BFGS), takes the inverse Hessian of the negative log
# joint there as the covariance, and pushes Gaussian draws through the model for the
# reward. It is local: it sees the curvature at the mode and nothing of the
# posterior's shape away from it.

# %%
t0 = time.perf_counter()
lap = laplace(
    model, X, mdp, demos, steps=LBFGS_STEPS, num_samples=NUM_DRAWS, progress=False, **OPTIONS
)
results["Laplace"] = (lap.samples["reward"], time.perf_counter() - t0)
print(lap.fit)

# %% [markdown]
# ## 4. The fast posterior at the fit
#
# `laplace_posterior(paper)` keeps the paper's fit (its params and learned kernel
# hyperparameters) and puts a Gaussian over the latents that do not live on the
# states, V and f: at the mode of the log joint with B and D at their conditional
# means (a few Newton steps from the fitted point), with the exact Hessian through
# the planner as precision (raised to the prior's where it is lower: no direction
# wider than the prior), and the reward linearised around the mode. It takes
# seconds on top of the fit; the time below includes the paper fit's.

# %%
t0 = time.perf_counter()
fast = laplace_posterior(paper)
draws = posterior_rewards(fast, NUM_DRAWS, seed=1)
paper_seconds = results["PaperGuide + PaperBound"][1]  # the fit it starts from
results["fast (laplace_posterior)"] = (draws, paper_seconds + time.perf_counter() - t0)
info = fast.info["laplace"]
print(f"{info['dimension']} Gaussian dimensions ({', '.join(info['sites'])}), "
      f"{info['newton_steps']} Newton steps, largest gradient entry {info['max_abs_grad']:.1e}, "
      f"{info['clipped']} directions raised to the prior's precision")  # fmt: skip

# %% [markdown]
# ## 5. NUTS
#
# `nuts_posterior(paper)` runs NumPyro's NUTS on the program with the same params
# and hyperparameters held as the fast posterior, so the two target the same
# posterior. Each leapfrog step solves the soft Bellman equation and its tangent
# system once (implicit differentiation), which is what limits NUTS to small
# worlds. Three choices make it mix: B and D are non-centred (`reparam="auto"`:
# D | B has precision λ = 50 / var(D_init), a narrow funnel in the centred form, a
# unit Gaussian after the change of variables); the mass matrix is dense over V and
# f, whose posterior is strongly correlated; and each chain starts at its own draw
# from the fast posterior, which also gives the warm-up its first mass matrix.

# %%
t0 = time.perf_counter()
nuts = nuts_posterior(
    paper, num_warmup=NUTS_WARMUP, num_samples=NUTS_SAMPLES, num_chains=NUTS_CHAINS,
    progress=False,
)  # fmt: skip
draws = nuts.samples["reward"].reshape(-1, world.num_states)
results["NUTS"] = (draws, paper_seconds + time.perf_counter() - t0)
steps = nuts.extra_fields["num_steps"]
print(
    f"{nuts.num_chains} chain(s) x {nuts.num_samples} draws, {nuts.chain_method}; "
    f"{steps.mean():.0f} leapfrog steps per draw, "
    f"{int(nuts.extra_fields['diverging'].sum())} divergences"
)

# %% [markdown]
# Before NUTS can serve as the reference, its own diagnostics: R-hat compares the
# chains (near 1 when they agree), the bulk and tail effective sample sizes say how
# many independent draws the correlated chains are worth, and the tree size says
# how hard each draw was to make (a tree of depth d takes up to 2^d − 1 leapfrog
# steps). `identified_diagnostics` computes them on what the demonstrations
# identify: the reward, the centred reward (the likelihood cannot see a constant
# added to r) and the soft policy. V and f are only weakly identified (they reach
# the reward through a kernel with long lengthscales), so their chains may wander
# while the rewards agree. Notebook 04 goes through these in detail.

# %%
depth = np.ceil(np.log2(steps + 1)).astype(int)
print(f"{nuts.num_chains * nuts.num_samples} draws; tree depth median {np.median(depth):.0f}, "
      f"largest {depth.max()}")  # fmt: skip
dp.inference.identified_diagnostics(nuts, mdp).round(3)

# %% [markdown]
# The centred reward and the soft policy pass the usual thresholds (R-hat at most
# 1.01, bulk ESS at least 100 per chain): R-hat 1.005 and 1.007, bulk ESS 1017
# and 1157 of 2,000 draws, no divergences, trees of median depth 5 (47 leapfrog
# steps per draw on average). The reward itself, whose level only the prior
# informs, mixes more slowly: R-hat 1.023, over the threshold, and bulk ESS 197,
# short of 400, so its level carries a larger Monte-Carlo error than the rest;
# longer chains would settle it. The comparisons below lean on the posterior mean and the centred
# reward. (Notebook 04 runs the same sampler at its own fit: there the centred
# reward and the soft policy pass, and the reward's level passes too, with R-hat
# 1.006 and bulk ESS 656.)

# %% [markdown]
# ## Side by side
#
# The table gives each scheme's wall time (compilation included: on a world this
# small it is most of the time for the SVI schemes), the EVD of its posterior-mean
# reward, and how far its mean and standard deviation are from NUTS's, averaged
# over states. The means are compared centred (each draw's mean over states
# subtracted): the likelihood cannot see a constant added to the reward, so the
# reward's level is the prior's alone, and only the centred reward is what the
# demonstrations identify.


# %%
def centred(draws):
    return draws - draws.mean(1, keepdims=True)


ref_mean = centred(results["NUTS"][0]).mean(0)
ref_std = centred(results["NUTS"][0]).std(0)
rows = []
for name, (draws, seconds) in results.items():
    mean = draws.mean(0)
    rows.append(
        {
            "scheme": name,
            "seconds": seconds,
            "EVD of mean": float(dp.expected_value_difference(mdp, world.reward, mean)),
            "mean |Δ centred mean| vs NUTS": np.abs(centred(draws).mean(0) - ref_mean).mean(),
            "mean std": draws.std(0).mean(),
            "mean std, centred": centred(draws).std(0).mean(),
        }
    )
pd.DataFrame(rows).set_index("scheme").round(3)

# %% [markdown]
# Read out: Laplace (over every latent) and NUTS give the best posterior-mean
# rewards (EVD 0.68 and 0.37); the paper's guide and the fast posterior (a Laplace
# approximation a few Newton steps from the paper fit's point) both reach 1.31,
# and AutoNormal 1.59. So NUTS at the paper fit's hyperparameters finds a better
# posterior-mean reward than the fit's own point. The fast posterior costs 8.5 s on
# top of the 7.5 s fit (its seconds above include the fit's), NUTS 117 s. Laplace's
# MAP fit ran to its 1000-step limit without meeting its stopping tolerance
# (`converged=False` above; AutoNormal's too, at its 2000 steps), so its mode, and
# the curvature it takes there, are approximate. The centred means are closest to
# NUTS's for AutoNormal (0.21 on average) and Laplace (0.40); the paper's guide and the fast posterior are 0.55
# and 0.61 away. The standard deviations of the centred reward, averaged over
# states: 0 for the paper's guide, 0.40 for AutoNormal, 0.99 for Laplace, 0.69
# for the fast posterior and 0.61 for NUTS. On the reward itself every family
# with a spread is wider (1.23 for NUTS), the reward's level being left to the
# prior.

# %% [markdown]
# Centred posterior means on one colour scale (top) and standard deviations of the
# centred reward on another (bottom): zero everywhere for the paper's point-mass
# reward, about two thirds of NUTS's for mean-field AutoNormal, about 1.6 times
# NUTS's for Laplace over every latent, and about 13% above NUTS's for the fast
# posterior.

# %%
means = {name: centred(draws).mean(0) for name, (draws, _) in results.items()}
stds = {name: centred(draws).std(0) for name, (draws, _) in results.items()}
display(dp.plotting.plot_rewards(world, means))
dp.plotting.plot_rewards(world, stds, cmap="magma", vmin=0.0)

# %%
fig, axes = plt.subplots(1, 2, figsize=(8, 3.6), layout="constrained")
for name in results:
    if name != "NUTS":
        axes[0].plot(ref_mean, means[name], "o", ms=4, label=name)
        axes[1].plot(ref_std, stds[name], "o", ms=4, label=name)
for ax, what in zip(axes, ["mean of the centred reward", "std of the centred reward"], strict=True):
    lo, hi = ax.get_xlim()
    ax.plot([lo, hi], [lo, hi], "--", color="0.5", lw=1)
    ax.set_xlabel(f"NUTS: {what}")
    ax.set_ylabel(f"approximation: {what}")
axes[0].legend(fontsize="small", frameon=False)
plt.show()

# %% [markdown]
# Reading the comparison: points on the diagonal agree with NUTS. The centred means
# of Laplace, the paper's guide and the fast posterior lie along steeper lines
# than the diagonal (more extreme rewards than NUTS's mean: up to about 2.4 where
# NUTS has 1.9, down to about −2.8 where it has −1.3); AutoNormal's lie nearest the
# diagonal, yet its reward's EVD is the worst of the five (1.59): a mean reward
# close to NUTS's state by state is not one that makes the agent act as NUTS's
# does. On the right, the fast posterior lies above the diagonal in most states
# (wider than NUTS); Laplace is wider still; AutoNormal's is narrower and nearly
# the same in every state; the paper's guide has none. The paper's guide is built for speed and transfer (its
# q(D) is recomputed on any new world's features) and gives a point reward;
# `laplace_posterior` (what `run_method(..., posterior="auto")` runs) adds reward
# uncertainty to it in seconds, and NUTS at the same fit is the reference on a small
# world once its diagnostics pass. Notebook 04 runs the diagnostics in full;
# `bench/calibration.py` checks the calibration of the fast posterior and NUTS over
# 20 worlds drawn from the prior (its table is on the benchmarks page).
