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
# to (posterior predictive demonstrations against the observed ones), and where the
# reward is uncertain. What it teaches: reading an IRL posterior with ArviZ, and
# which of its quantities the demonstrations identify.
#
# Float64 first, as in notebook 01 (the library never switches it itself). `DGPIRL_SMALL=1` runs everything on tiny worlds with few steps (the tests do); the stored outputs are the full run's.

# %%
import os
import warnings

warnings.filterwarnings("ignore", message="IProgress not found")  # tqdm, no ipywidgets

SMALL = os.environ.get("DGPIRL_SMALL") == "1"  # a quick run on tiny worlds (the tests)

import jax

jax.config.update("jax_enable_x64", True)

import arviz as az
import matplotlib as mpl
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from numpyro.infer import Predictive

import dgpirl_ppl as dp
from dgpirl_ppl.inference import identified_diagnostics, to_inference_data

# %matplotlib inline
# %config InlineBackend.figure_format = "png"
mpl.rcParams["figure.dpi"] = 72

SIZE, SEED = (5, 22) if SMALL else (6, 6)
NUM_DEMOS = 12 if SMALL else 16
NUTS = dict(num_warmup=30, num_samples=30) if SMALL else dict(num_warmup=500, num_samples=500)
NUM_CHAINS = 2 if SMALL else 4  # R-hat compares chains: at least two
print("quick run (DGPIRL_SMALL=1)" if SMALL else "full run")

# %% [markdown]
# The world and model of `03_inference_schemes`: an object world, DGP-IRL with one
# latent layer of width 2 and every second state as an inducing state.
# `run_method(..., posterior="nuts")` fits the model (the paper's guide and bound)
# and then runs NUTS on it with the fit's params and learned kernel hyperparameters
# held (an empirical-Bayes posterior over V, B, D and f), with the choices that
# make its chains mix (notebook 03, section 5, says what they are and why).

# %%
world = dp.worlds.objectworld(size=SIZE, seed=SEED, placement_prob=0.1)
demos = world.sample_demonstrations(jax.random.PRNGKey(0), num=NUM_DEMOS, length=8)
X, mdp, n = world.features, world.mdp, world.shape[1]
OPTIONS = dict(layers=(2,), inducing=np.arange(0, world.num_states, 2), input_connected=False)

fitted = dp.experiments.run_method(
    "dgpirl", X, mdp, demos, posterior="nuts", posterior_options=dict(num_chains=NUM_CHAINS, **NUTS), **OPTIONS,
)  # fmt: skip
nuts = fitted.posterior
print(f"fit: {fitted.seconds:.0f} s; NUTS, {nuts.num_chains} chains x {nuts.num_samples} draws: "
      f"{nuts.seconds:.0f} s")  # fmt: skip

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

# %% [markdown]
# The latents are only *weakly identified*, though. V, B and D reach the reward
# only through the reward kernel between the latent points and the reward GP's
# inducing inputs, whose lengthscales are long, so many latent configurations
# (traded off against f) give nearly the same reward, and the chains can wander
# along directions the reward hardly sees. The likelihood is moreover unchanged by
# adding a constant to the reward (a soft policy does not see it), so the reward's
# level is informed by the prior alone. What the demonstrations determine is the
# *centred* reward r − mean_s r and the soft-optimal policy it gives; with the
# reward itself, these are the quantities to judge convergence by
# (`identified_diagnostics` computes their worst R-hat and smallest ESS over every
# state and action):

# %%
identified_diagnostics(nuts, mdp).round(3)

# %%
stats = idata.sample_stats
print(f"divergent transitions: {int(stats['diverging'].sum())}")
depth = stats["tree_depth"].values
print(f"tree depth: mean {depth.mean():.1f}, max {depth.max()}")
print(f"step size per chain: {stats['step_size'].mean('draw').values.round(4).tolist()}")

# %% [markdown]
# On what the demonstrations identify, **these chains have converged** by the
# thresholds above: R-hat is at most 1.008 over every state of the centred reward
# and 1.005 over every action of the soft policy, whose smallest bulk ESS are 1,151
# and 1,046 of 2,000 draws (tail ESS at least 1,131). The reward itself, whose level
# only the prior informs, passes too: R-hat 1.006 with a bulk ESS of 656. The
# weakly identified latents lag, as expected: V, B and D reach R-hat 1.031 to
# 1.032 with a bulk ESS of about 102, f 1.033 and 109; they are not reported on.
# There are no divergences, trees of depth 6.0 on average (at most 6, under the
# cap of 10) and step sizes of 0.081 to 0.093. Started from a uniform draw with a
# diagonal mass matrix instead, the same sampler took trees of depth 8 (255
# leapfrog steps) on every draw and had not converged after 2 × 300 draws (R-hat
# 1.025 on the reward; `DESIGN-NOTES.md` has the comparison).

# %% [markdown]
# Trace plots (left: the per-chain marginal densities, right: the draws in order)
# should look like stationary noise with overlapping densities; rank plots
# (histograms of each chain's ranks among all draws) should be flat and alike
# across chains. A chain stuck in one region shows as a sloping or lopsided rank
# histogram long before the trace looks wrong. Here the four chains' rank
# histograms are flat within their noise for all three states.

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
# correlation is printed below; with 16 trajectories it is noisy). The map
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
# hide each other.) Here one of the 16 demonstrations has k above 0.7: number 15
# (k 0.79), half of whose steps are in states that no other demonstration
# visits; the next, number 1 (k 0.59), has a quarter, number 14 (k 0.51) none and
# number 8 (k 0.49) three quarters; over all 16 the rank correlation of k and
# novelty is 0.56.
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
# nuts.model: the model NUTS ran (the fit's params and hyperparameters held);
# get_samples(): every site's draws, chains flattened
predictive = Predictive(nuts.model, posterior_samples=nuts.get_samples(), return_sites=["demos"])
replicated = predictive(
    jax.random.PRNGKey(1), X, mdp, None, num_demos=demos.num, length=demos.length, **nuts.kwargs
)["demos"]  # (draws, N, T, 2) state-action pairs
rep_visits = np.stack(
    [np.bincount(d[..., 0].ravel(), minlength=world.num_states) for d in np.asarray(replicated)]
)
lo, hi = np.quantile(rep_visits, [0.05, 0.95], axis=0)
inside = np.mean((visits >= lo) & (visits <= hi))
print(f"{len(rep_visits)} replicated sets of demonstrations")
print(f"observed visits inside the 90% predictive interval: {100 * inside:.0f}% of states")
top_state = int(np.argmax(visits))
print(f"most visited state {top_state}: {visits[top_state]} visits, predictive mean "
      f"{rep_visits.mean(0)[top_state]:.1f} (90% interval {lo[top_state]:.0f} to {hi[top_state]:.0f})")  # fmt: skip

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
# but the intervals span most of the range: the most visited state (state 5, 15
# visits) has a predictive mean of 8.2 and a 90% interval from 1 to 18.
#
# ## Where the reward is uncertain
#
# The posterior standard deviation should be largest where the demonstrations say
# least. For the reward itself it lies between 1.04 and 1.36 in every state: most
# of it is common to all states, the reward's overall level, which the MaxEnt
# likelihood cannot see. The centred reward r − mean_s r removes that shift (the
# map shows its posterior mean and standard deviation): its standard deviation
# is 0.51 to 0.86 in states visited at most twice and 0.40 to 0.51 in those
# visited 7 to 15 times.

# %%
std = reward_draws.std(0)
centred_draws = reward_draws - reward_draws.mean(1, keepdims=True)
centred_std = centred_draws.std(0)
print(f"posterior std of the reward: {std.min():.2f} to {std.max():.2f} over the states")
for few, many in [(0, 2), (3, 6), (7, visits.max())]:
    where = (visits >= few) & (visits <= many)
    if where.any():
        print(f"centred reward's std in states visited {few} to {many} times: "
              f"{centred_std[where].min():.2f} to {centred_std[where].max():.2f}")  # fmt: skip
display(dp.plotting.plot_reward_uncertainty(world, centred_draws.mean(0), centred_std))
fig, ax = plt.subplots(figsize=(4.2, 3.2), layout="constrained")
jitter = np.random.default_rng(0).uniform(-0.15, 0.15, visits.size)
ax.plot(visits + jitter, std, "o", ms=4, label="reward")
ax.plot(visits + jitter, centred_std, "s", ms=4, label="centred reward")
ax.set_xlabel("visits in the demonstrations")
ax.set_ylabel("posterior std")
ax.legend(frameon=False)
plt.show()

# %% [markdown]
# ## Where to go next
#
# How the library's other posteriors compare with NUTS on this world (the fast
# `posterior="auto"`, Laplace over every latent, AutoNormal and the paper's guide,
# their means and spreads state by state) is notebook 03's subject. Whether credible intervals are *calibrated*, right 50% and 90% of the
# time against rewards drawn from the model's prior, is a question over many
# worlds, not one; `bench/calibration.py` asks it (simulation-based calibration
# over 20 worlds), and its current table is on the documentation's benchmarks
# page, "Calibration of reward posteriors".
