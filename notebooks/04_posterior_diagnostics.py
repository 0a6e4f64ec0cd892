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
# # Posterior diagnostics with ArviZ
#
# NUTS on a small DGP-IRL model, then the checks a posterior deserves before it is
# believed: convergence (`az.summary`, R-hat, effective sample sizes, trace and rank
# plots), which demonstrations the posterior leans on (per-demonstration PSIS-LOO
# and its Pareto k), whether the fitted model reproduces the behaviour it was fitted
# to (posterior predictive demonstrations against the observed ones), where the
# reward is uncertain, and whether its credible intervals are calibrated.
#
# We switch JAX to float64 first. That is a choice for your own session: the GP algebra (Cholesky factors of kernel matrices with a jitter of 1e-6 of the kernel variance) is reliable in float64, and the library never flips this global switch behind your back. `DGPIRL_SMALL=1` in the environment runs everything on tiny worlds with few steps (the test suite does this); the stored outputs come from the full run.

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
from numpyro.infer import Predictive

import dgpirl_ppl as dp
from dgpirl_ppl.inference import run_nuts, to_inference_data

# %matplotlib inline
# %config InlineBackend.figure_format = "png"
mpl.rcParams["figure.dpi"] = 72

SIZE, SEED = (5, 22) if SMALL else (6, 6)
NUM_DEMOS = 12 if SMALL else 16
NUTS = dict(num_warmup=30, num_samples=30) if SMALL else dict(num_warmup=500, num_samples=500)
NUM_CHAINS = 2  # R-hat compares chains: at least two
print("quick run (DGPIRL_SMALL=1)" if SMALL else "full run")

# %% [markdown]
# The world and model of `03_inference_schemes`: an object world, DGP-IRL with one
# latent layer of width 2 and every second state as an inducing state.

# %%
world = dp.worlds.objectworld(size=SIZE, seed=SEED, placement_prob=0.1)
demos = world.sample_demonstrations(jax.random.PRNGKey(0), num=NUM_DEMOS, length=8)
X, mdp, n = world.features, world.mdp, world.shape[1]
model = dp.models.dgpirl
OPTIONS = dict(layers=(2,), inducing=np.arange(0, world.num_states, 2))

nuts = run_nuts(model, X, mdp, demos, num_chains=NUM_CHAINS, progress=False, **NUTS, **OPTIONS)
print(f"{nuts.num_chains} chains x {nuts.num_samples} draws: {nuts.seconds:.0f} s")

# %% [markdown]
# `to_inference_data` converts the result: `posterior` holds every latent and the
# `reward` with dims (chain, draw, state); `log_likelihood` holds one MaxEnt-IRL
# log-likelihood per demonstration and draw (what LOO needs); `sample_stats` the
# NUTS diagnostics; `observed_data` the demonstrations as (demonstration, step,
# (state, action)) pairs.

# %%
idata = to_inference_data(nuts)
print(idata)
{name: dict(var.sizes) for name, var in idata.posterior.data_vars.items()}

# %% [markdown]
# ## Convergence
#
# `az.summary` for a few states: the highest and lowest true reward, and the least
# and most visited by the demonstrations. `r_hat` compares the chains (rank
# normalised, split); values above 1.01 mean the chains have not mixed. `ess_bulk`
# and `ess_tail` are effective sample sizes for the centre and the 5%/95% quantiles;
# below about 100 per chain the Monte-Carlo error of the summaries is large. (The
# quick run's 30 draws per chain are far too few: expect warnings there.)

# %%
visits = np.bincount(np.asarray(demos.states).ravel(), minlength=world.num_states)
order = np.argsort(world.reward, kind="stable")
SHOW = list(dict.fromkeys([
    int(order[-1]), int(order[0]), int(np.argmin(visits)), int(np.argmax(visits))
]))  # fmt: skip
az.summary(idata, var_names=["reward"], coords={"state": SHOW})

# %% [markdown]
# Over all states and all latent sites, the worst R-hat and the smallest bulk ESS,
# with the sampler's own diagnostics: divergent transitions (the step size is too
# large for the local curvature: biased draws) and the tree depth (10 is NUTS's
# cap; hitting it means long, correlated trajectories).

# %%
rhat, ess = az.rhat(idata), az.ess(idata, method="bulk")
pd.DataFrame(
    {
        "max R-hat": {v: float(rhat[v].max()) for v in rhat.data_vars},
        "min bulk ESS": {v: float(ess[v].min()) for v in ess.data_vars},
    }
).round(3)

# %%
stats = idata.sample_stats
print(f"divergent transitions: {int(stats['diverging'].sum())}")
depth = stats["tree_depth"].values
print(f"tree depth: mean {depth.mean():.1f}, max {depth.max()}")
print(f"step size per chain: {stats['step_size'].mean('draw').values.round(4).tolist()}")

# %% [markdown]
# By the thresholds above, **these chains have not converged**. The latents have
# R-hat up to 1.063 (f) and 1.045 (B, D), above 1.01, and bulk ESS of about 44 to
# 47 out of 1,000 draws, far below 100 per chain. The reward is a function of those
# latents and looks better (R-hat 1.012, bulk ESS 203), so it varies little along
# the directions in which the chains are still wandering. There are no divergences,
# but every draw took a tree of depth 8 (255 leapfrog steps, under the cap of 10)
# with a step size of about 0.02: small steps and long, correlated trajectories.
# So the summaries below come with large Monte-Carlo errors. Longer chains, or a
# parameterisation in which the posterior is easier to traverse, are what this
# model needs before NUTS can serve as an exact reference.

# %% [markdown]
# Trace plots (left: the per-chain marginal densities, right: the draws in order)
# should look like stationary noise with overlapping densities; rank plots
# (histograms of each chain's ranks among all draws) should be flat and alike
# across chains. A chain stuck in one region shows as a sloping or lopsided rank
# histogram long before the trace looks wrong.

# %%
coords = {"state": SHOW[:3]}
az.plot_trace(idata, var_names=["reward"], coords=coords, figsize=(8, 4.5), compact=False)
plt.gcf().set_layout_engine("constrained")

# %%
az.plot_rank(idata, var_names=["reward"], coords=coords, figsize=(9, 2.8))
plt.gcf().set_layout_engine("constrained")

# %% [markdown]
# ## Which demonstrations matter: PSIS-LOO
#
# `az.loo(idata, pointwise=True)` estimates, for every demonstration i, the
# log predictive density of that trajectory under the posterior fitted without it,
# by Pareto-smoothed importance sampling with weights 1 / p(demo_i | draw). The
# shape parameter k of the fitted Pareto tail says how far the posterior moves when
# demonstration i is left out: k < 0.7 and the estimate is reliable; k ≥ 0.7 marks
# an *influential* demonstration whose removal changes the posterior a lot (ArviZ
# warns; we silence the warning and look at k ourselves).

# %%
with warnings.catch_warnings():
    warnings.simplefilter("ignore", UserWarning)
    loo = az.loo(idata, pointwise=True)
print(loo)
k = loo.pareto_k.values

# %% [markdown]
# A demonstration is influential when it is the only evidence about the states it
# visits. Its *novelty* is the fraction of its steps spent in states that no other
# demonstration visits; influential demonstrations tend to be novel ones (the
# correlation is printed below; with a dozen trajectories it is noisy). The map
# draws the three demonstrations with the largest k over the posterior-mean reward.

# %%
S_demo = np.asarray(demos.states)
novelty = []
for i, states in enumerate(S_demo):
    others = np.bincount(np.delete(S_demo, i, axis=0).ravel(), minlength=world.num_states)
    novelty.append(float(np.mean(others[states] == 0)))
table = pd.DataFrame({"pareto k": k, "novelty": novelty, "states": [s.tolist() for s in S_demo]})
table.index.name = "demonstration"
rho = table["pareto k"].corr(table["novelty"], method="spearman")
print(f"rank correlation of k and novelty: {rho:.2f}")
table.sort_values("pareto k", ascending=False).head(5).round(2)

# %%
reward_draws = idata.posterior["reward"].values.reshape(-1, world.num_states)
ax = dp.plotting.plot_reward(world, reward_draws.mean(0), title="posterior mean")
for rank, i in enumerate(np.argsort(-k)[:3]):
    ys, xs = np.divmod(S_demo[i], n)
    xs, ys = xs + 0.12 * (rank - 1), ys + 0.12 * (rank - 1)  # keep paths apart
    ax.plot(xs, ys, "-o", ms=3, lw=1.5, color=f"C{rank}", label=f"demo {i}: k = {k[i]:.2f}")
    ax.plot(xs[0], ys[0], "s", ms=7, color=f"C{rank}")
ax.legend(loc="upper left", bbox_to_anchor=(1.25, 1.0), fontsize="small", frameon=False)
ax.figure

# %% [markdown]
# (Squares mark the start states; the paths are offset slightly so that they do not
# hide each other.)
#
# ## Posterior predictive demonstrations
#
# With `demos=None` the model *simulates* demonstrations: the `demos` site rolls
# the soft policy of the reward through the MDP from uniform start states, as the
# expert's were generated. `Predictive` with the NUTS draws of the latents gives one
# replicated set of demonstrations per draw. The statistic is the state-visitation
# count: a posterior that explains the behaviour reproduces the observed counts
# within its predictive spread.

# %%
latents = {  # chains and draws flattened
    name: nuts.samples[name].reshape(-1, *nuts.samples[name].shape[2:])
    for name in ("V", "B", "D", "f")
}
predictive = Predictive(model, posterior_samples=latents, return_sites=["demos"])
replicated = predictive(
    jax.random.PRNGKey(1), X, mdp, None, num_demos=demos.num, length=demos.length, **OPTIONS
)["demos"]  # (draws, N, T, 2) state-action pairs
rep_visits = np.stack(
    [np.bincount(d[..., 0].ravel(), minlength=world.num_states) for d in np.asarray(replicated)]
)
lo, hi = np.quantile(rep_visits, [0.05, 0.95], axis=0)
inside = np.mean((visits >= lo) & (visits <= hi))
print(f"{len(rep_visits)} replicated sets of demonstrations")
print(f"observed visits inside the 90% predictive interval: {100 * inside:.0f}% of states")

# %%
display(dp.plotting.plot_rewards(
    world, {"observed visits": visits, "posterior predictive mean": rep_visits.mean(0)}, cmap="viridis"
))  # fmt: skip
fig, ax = plt.subplots(figsize=(4.2, 3.6), layout="constrained")
mean = rep_visits.mean(0)
ax.errorbar(mean, visits, xerr=[mean - lo, hi - mean], fmt="o", ms=3, lw=0.8, alpha=0.7)
top = max(hi.max(), visits.max()) + 1
ax.plot([0, top], [0, top], "--", color="0.5", lw=1)
ax.set_xlabel("predicted visits (mean, 90% interval)")
ax.set_ylabel("observed visits")
plt.show()

# %% [markdown]
# States far above the diagonal are visited more by the expert than the fitted
# reward explains (the posterior undervalues them); far below, the reverse. With a
# handful of trajectories the predictive intervals are wide, so this check detects
# gross misfit only. Here every state's observed count is inside its 90% interval,
# but the intervals span most of the range: the most visited state (15 visits) has
# a predictive mean of about 8.5.
#
# ## Where the reward is uncertain
#
# The posterior standard deviation of the reward should be largest where the
# demonstrations say least. Here it falls from about 1.3 to 1.4 in states visited
# once or never to about 1.15 in the most visited ones, a narrow range. Most of
# the spread is common to all states, which is what a shift of the whole reward
# would give, since the MaxEnt likelihood cannot see a constant added to r.

# %%
std = reward_draws.std(0)
display(dp.plotting.plot_reward_uncertainty(world, reward_draws.mean(0), std))
fig, ax = plt.subplots(figsize=(4.2, 3.2), layout="constrained")
ax.plot(visits + np.random.default_rng(0).uniform(-0.15, 0.15, visits.size), std, "o", ms=4)
ax.set_xlabel("visits in the demonstrations")
ax.set_ylabel("posterior std of the reward")
plt.show()

# %% [markdown]
# ## Calibration
#
# Are the 50% and 90% credible intervals right 50% and 90% of the time? Against the
# object world's reward the question is ill-posed (that reward is not a draw from
# the model's prior, and IRL fixes a reward only up to a shift). Simulation-based
# calibration asks it properly: draw a reward *from the model's prior* on a grid
# with random features, simulate demonstrations from it with the same model, infer
# the posterior by NUTS, and count how often the true reward lies in each central
# interval. This is one repetition of `bench/calibration.py` (which repeats it and
# compares the variational families); the states of one world are correlated, so a
# single repetition shows gross miscalibration only.

# %%
rng = np.random.default_rng(0)
grid = dp.worlds.gridworld(SIZE, features=rng.normal(size=(SIZE * SIZE, 3)))
prior = Predictive(model, num_samples=1)(
    jax.random.PRNGKey(100), grid.features, grid.mdp, None, num_demos=NUM_DEMOS, length=8, **OPTIONS
)
truth = np.asarray(prior["reward"][0])
sim_demos = dp.Demonstrations.from_array(np.asarray(prior["demos"][0]))
sim = run_nuts(
    model, grid.features, grid.mdp, sim_demos, num_chains=NUM_CHAINS, seed=1, progress=False,
    **NUTS, **OPTIONS,
)  # fmt: skip
draws = sim.samples["reward"].reshape(-1, grid.num_states)

levels = np.array([0.1, 0.3, 0.5, 0.7, 0.9])
coverage = []
for level in levels:
    q_lo, q_hi = np.quantile(draws, [(1 - level) / 2, (1 + level) / 2], axis=0)
    coverage.append(np.mean((truth >= q_lo) & (truth <= q_hi)))
print(dict(zip(levels.round(1).tolist(), np.round(coverage, 2).tolist(), strict=True)))
dp.plotting.plot_calibration(levels, coverage, labels=["NUTS"]).figure

# %% [markdown]
# Points below the diagonal are over-confident intervals, above it too wide ones.
# In this repetition every level covers more than its share (0.72 at 50%, all
# states at 70% and 90%), so the intervals are too wide. Exact inference is
# calibrated by construction, so a clear departure points to unconverged chains
# (see the diagnostics above), not to the model. With one repetition on correlated
# states this is a hint, not a measurement: `bench/calibration.py` repeats it.
