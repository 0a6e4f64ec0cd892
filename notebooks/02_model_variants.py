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
# # Model variants: deeper, input-connected, another kernel, your own model
#
# A reward model is a NumPyro program, so a variant is either an argument of
# `dp.models.dgpirl` or a short function of your own. This notebook fits the
# recommended setting (one latent layer of width 2, input-connected; what
# `run_method("dgpirl")` uses), a wider layer, a deeper stack, an
# input-connected wide layer and a layer with learned kernel hyperparameters,
# then writes two models from scratch: a GP reward model with a Matérn kernel out
# of the library's likelihood and GP pieces, and a deep-GP reward model with a
# Matérn latent layer out of its blocks, which keeps the paper's variational
# family and bound. It compares them by their objectives, the log-likelihood of
# held-out demonstrations, and training and transfer EVD.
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

import jax.numpy as jnp
import matplotlib as mpl
import matplotlib.pyplot as plt
import numpy as np
import numpyro
import numpyro.distributions as dist
import optax
import pandas as pd
from numpyro.infer.autoguide import AutoDelta

import dgpirl_ppl as dp
from dgpirl_ppl import gp
from dgpirl_ppl.experiments import run_method
from dgpirl_ppl.inference import PaperBound, PaperGuide, bound_terms, fit, predict_reward

# %matplotlib inline
# %config InlineBackend.figure_format = "png"
mpl.rcParams["figure.dpi"] = 72

SIZE = 8 if SMALL else 16
NUM_DEMOS = 16 if SMALL else 32
STEPS = 60 if SMALL else 500
print("quick run (DGPIRL_SMALL=1)" if SMALL else "full run")

# %% [markdown]
# One object world for training, demonstrations in it, a second batch of
# demonstrations from the same expert held out for evaluation, and one fresh world
# for transfer (see `01_quickstart` for the benchmark).

# %%
world = dp.worlds.objectworld(size=SIZE, seed=0)
new = dp.worlds.objectworld(size=SIZE, seed=1)
demos = world.sample_demonstrations(jax.random.PRNGKey(0), num=NUM_DEMOS, length=8)
held_out = world.sample_demonstrations(jax.random.PRNGKey(1), num=64, length=8)
X, mdp = world.features, world.mdp
print(world, demos, held_out, sep="\n")

# %% [markdown]
# ## Variants as arguments
#
# `dgpirl`'s options change the program, not a configuration file:
#
# * `layers=(6, 4)` stacks a second latent layer on the first: sites `V2`, `B2`,
#   `D2`, whose inducing inputs live in the first layer's latent space (learned);
#   the reward GP then reads `D2`. Any depth works, and `PaperGuide` builds the
#   paper's family for each layer.
# * `input_connected=True` appends the inputs X to the last latent layer before
#   the reward GP (the paper's input-connected deep GP), so the reward can use the
#   raw features where the latent layer loses them.
# * `learn_kernel=True, noise=False`: the plain ARD squared-exponential kernel
#   (without the toolkit's uniform-noise variant), with variance and inverse squared
#   lengthscales latent under log-normal priors centred on the data-driven values
#   (`PaperGuide` puts point masses on them). The prior is what keeps
#   log N(f̃ | 0, K_ZZ) from growing without bound as the kernel collapses.
#
# A trace of the deeper model shows its sites:

# %%
deep_trace = numpyro.handlers.trace(numpyro.handlers.seed(dp.models.dgpirl, 0)).get_trace(
    X, mdp, demos, layers=(6, 4)
)
{name: site["value"].shape for name, site in deep_trace.items() if site["type"] == "sample"}

# %%
VARIANTS = {
    "recommended: (2,), input-connected": dict(layers=(2,), input_connected=True),
    "layers=(4,)": dict(layers=(4,)),
    "layers=(6, 4)": dict(layers=(6, 4)),
    "input-connected": dict(layers=(4,), input_connected=True),
    "learned SE kernel": dict(layers=(4,), learn_kernel=True, noise=False),
}
fits = {}
for name, options in VARIANTS.items():
    fits[name] = fit(
        dp.models.dgpirl,
        PaperGuide(dp.models.dgpirl),
        X,
        mdp,
        demos,
        steps=STEPS,
        optimizer=optax.adam(0.05),
        loss=PaperBound(),
        progress=False,
        **options,
    )
    print(f"{name:>18}: {fits[name]}")


# %% [markdown]
# ## A model from scratch
#
# The same conventions make a model of your own a drop-in: a function
# `model(features, mdp, demos=None, **options)` that records
# `numpyro.deterministic("reward", r)` and observes the demonstrations with
# `dp.MaxEntIRL` in a plate `"demonstrations"` (one trajectory per event, so
# per-demonstration log-likelihoods and simulation with `demos=None` work; use
# `dp.maxent_irl_factor` if you need neither). Data-driven constants are
# `numpyro.param`s behind `stop_gradient`, initialised from the training features
# and then frozen, so `predict_reward` on another world reuses the training values
# instead of recomputing them.
#
# Here: GPIRL with a Matérn-5/2 kernel instead of the squared exponential,
# k(x, x′) = β (1 + √5 ρ + 5ρ²/3) exp(−√5 ρ), ρ² = Σ_d Λ_d (x_d − x′_d)², in the
# toolkit's parameterisation by inverse squared lengthscales Λ, with log-normal
# priors on β and Λ and the DTC reward r = K_Xu K_uu⁻¹ u. The pieces from
# `dgpirl_ppl.gp`: `scaled_squared_distance`, `default_hyperparameters`,
# `add_jitter`, `cholesky`, `dtc_mean`, `select_inducing`.


# %%
def matern52(x1, x2, variance, inv_lengthscales):
    rho = jnp.sqrt(gp.scaled_squared_distance(x1, x2, inv_lengthscales) + 1e-12)
    s = jnp.sqrt(5.0) * rho
    return variance * (1.0 + s + s**2 / 3.0) * jnp.exp(-s)


def frozen(name, init):
    """A parameter fixed at its first (training) value."""
    return jax.lax.stop_gradient(numpyro.param(name, init))


def matern_gpirl(features, mdp, demos=None, *, inducing, num_demos=16, length=8):
    X = jnp.asarray(features)
    Xu = frozen("Xu", lambda _: X[jnp.asarray(inducing)])
    var0 = frozen("variance_default", lambda _: gp.default_hyperparameters(X).variance)
    ils0 = frozen("ils_default", lambda _: gp.default_hyperparameters(X).inv_lengthscales)
    variance = numpyro.sample("variance", dist.LogNormal(jnp.log(var0), 1.0))
    ils = numpyro.sample("inv_lengthscales", dist.LogNormal(jnp.log(ils0), 1.0).to_event(1))
    L_uu = gp.cholesky(gp.add_jitter(matern52(Xu, Xu, variance, ils), variance))
    u = numpyro.sample("u", dist.MultivariateNormal(jnp.zeros(Xu.shape[0]), scale_tril=L_uu))
    r = numpyro.deterministic("reward", gp.dtc_mean(matern52(X, Xu, variance, ils), L_uu, u))
    pairs = None if demos is None else demos.as_array()
    n, T = (num_demos, length) if pairs is None else pairs.shape[:2]
    with numpyro.plate("demonstrations", n):
        numpyro.sample("demos", dp.MaxEntIRL(mdp, r, length=T), obs=pairs)


# The toolkit's inducing set: every demonstrated state, topped up at random to 64.
inducing = gp.select_inducing(0, X, demos, min(64, world.num_states))
scratch = run_method(
    matern_gpirl, X, mdp, demos, guide=AutoDelta, steps=STEPS, lr=0.05, inducing=inducing
)
print(f"Matérn GPIRL ({len(inducing)} inducing states): {scratch.fit}")


# %% [markdown]
# `run_method` accepts the function as it accepts a method's name (a user model
# needs `guide=`); `AutoDelta` makes it a MAP fit over u, β and Λ, as GPIRL is.
#
# ## A deep-GP variant from scratch, with the paper's inference
#
# A deep-GP model of your own keeps the paper's variational family and its exact
# bound when its layers are built from two blocks: `dp.models.latent_layer` (sites
# V, B, D of one latent layer, any kernel object with `kernel(x1, x2)`, `.gram`,
# `.diag` and `.variance`) and `dp.models.reward_gp` (site f and the reward).
# `PaperGuide` runs the program hidden at its own point values and reads each
# layer off its sites: K_WW from V's prior, A = K_XW K_WW⁻¹ and B's variance from
# B's law, λ from D's noise. So q(B) is the program's own p(B | V, X) and
# `PaperBound` is the paper's bound for its kernel.
#
# Here: the recommended DGP-IRL (one latent layer of width 2, input-connected)
# with a Matérn-5/2 latent kernel (`gp.ARDMatern52`) instead of the toolkit's
# squared exponential, written out: the inducing states, the data-driven kernel
# defaults, λ = 50 / var(D_init) and the PCA start of ṽ (the V site's
# `infer["init"]`, which `latent_layer(..., init=)` sets) are the same choices
# `dgpirl` makes. The program declares its one layer in a `Structure`.


# %%
def pca(x, width):
    z = (x - x.mean(0)) / np.where(x.std(0) > 0, x.std(0), 1.0)
    return z @ np.linalg.svd(z, full_matrices=False)[2][:width].T


def matern_dgpirl(features, mdp, demos=None, *, inducing, width=2, num_demos=16, length=8):
    X = jnp.asarray(features)
    D0 = pca(np.asarray(features), width)  # (S, width) the initial latent coordinates
    H0 = np.concatenate([D0, np.asarray(features)], 1)  # the reward GP's initial inputs
    W = frozen("W", lambda _: X[jnp.asarray(inducing)])
    lat = gp.default_hyperparameters(X)
    var = frozen("kernel_variance_default", lambda _: lat.variance)
    ils = frozen("kernel_inv_lengthscales_default", lambda _: lat.inv_lengthscales)
    lam = frozen("lambda_default", lambda _: jnp.asarray(50.0 / D0.var()))
    D = dp.models.latent_layer(
        dp.models.LatentLayer("V", "B", "D"), X, width, W, gp.ARDMatern52(var, ils), lam,
        init=lambda: D0[inducing].T,
    )  # fmt: skip
    H = jnp.concatenate([D, X], 1)  # input-connected
    Z = numpyro.param("Z", lambda _: jnp.asarray(H0[inducing]))
    rew = gp.default_hyperparameters(jnp.asarray(H0))
    kernel = gp.ARDSquaredExponential(
        frozen("reward_kernel_variance_default", lambda _: rew.variance),
        frozen("reward_kernel_inv_lengthscales_default", lambda _: rew.inv_lengthscales),
    )
    r = dp.models.reward_gp(H, Z, kernel, site="f", reward="reward")
    pairs = None if demos is None else demos.as_array()
    n, T = (num_demos, length) if pairs is None else pairs.shape[:2]
    with numpyro.plate("demonstrations", n):
        numpyro.sample("demos", dp.MaxEntIRL(mdp, r, length=T), obs=pairs)


matern_dgpirl.structure = dp.models.Structure(
    layers=(dp.models.LatentLayer("V", "B", "D"),), reward_inducing="f"
)

matern_dgp = fit(
    matern_dgpirl,
    PaperGuide(matern_dgpirl),
    X,
    mdp,
    demos,
    steps=STEPS,
    optimizer=optax.adam(0.05),
    loss=PaperBound(),
    progress=False,
    inducing=inducing,
)
print(f"Matérn DGP-IRL: {matern_dgp}")
bound_terms(
    jax.random.PRNGKey(0),
    {k: jnp.asarray(v) for k, v in matern_dgp.params.items()},
    matern_dgpirl,
    PaperGuide(matern_dgpirl),
    X,
    mdp,
    demos,
    inducing=inducing,
)

# %% [markdown]
# The bound's terms are the paper's: `demos` the MaxEnt log-likelihood, `f` the
# reward GP's log prior, `V` minus the KL of q(V), `B` zero (q(B) is p(B | V, X)),
# `D` the λ term. A layer the guide cannot read (B written as a plain `Normal`,
# which forgets A) is refused with a `TypeError` naming the site.
#
# ## Comparison
#
# * **objective**: the fitted 𝓛 (−loss). For the DGP variants it is the paper's
#   bound; for the Matérn model, with point masses everywhere, the log joint
#   log p(demos, u, β, Λ) at the MAP point.
# * **log-lik (train / held-out)**: the MaxEnt-IRL log-likelihood per demonstrated
#   step, log π(a|s) averaged, at the fitted reward, on the training demonstrations
#   and on 64 fresh ones from the same expert. It is on the same scale for every
#   model (−log 5 ≈ −1.61 is a uniform policy), so it is the fair model comparison
#   here.
# * **EVD** on the training world and on the transfer world.


# %%
def loglik_per_step(reward, d):
    return float(dp.maxent_log_likelihood(mdp, reward, d)) / int(np.sum(d.lengths))


def row(name, objective, reward, transfer_reward, seconds):
    return {
        "model": name,
        "objective": objective,
        "log-lik train": loglik_per_step(reward, demos),
        "log-lik held-out": loglik_per_step(reward, held_out),
        "EVD train": float(dp.expected_value_difference(mdp, world.reward, reward)),
        "EVD transfer": float(dp.expected_value_difference(new.mdp, new.reward, transfer_reward)),
        "seconds": seconds,
    }


rows = [
    row(
        name,
        -res.loss,
        predict_reward(res, X, mdp),
        predict_reward(res, new.features, new.mdp),
        res.seconds,
    )
    for name, res in fits.items()
]
rows.append(
    row(
        "Matérn GPIRL (scratch)",
        -scratch.fit.loss,
        scratch.reward,
        scratch.predict(new.features, new.mdp),
        scratch.seconds,
    )
)
rows.append(
    row(
        "Matérn DGP-IRL (scratch)",
        -matern_dgp.loss,
        predict_reward(matern_dgp, X, mdp),
        predict_reward(matern_dgp, new.features, new.mdp),
        matern_dgp.seconds,
    )
)
pd.DataFrame(rows).set_index("model").round(3)

# %% [markdown]
# Do not rank models by the objective column. Under the paper's family q(D) is a
# point mass, so each latent layer contributes the log density of D̃ under
# N(B, λ⁻¹ I) at its mean, a constant (S m/2) log(λ/2π) that grows with the layer's
# width and with λ = 50 / var(D_init), rather than an entropy; a deeper or wider
# stack can gain hundreds of nats from it without fitting the demonstrations any
# better. `bound_terms` splits the bound by site (`demos` = log-likelihood,
# `f` = log N(f̃ | 0, K_ZZ), `V`, `V2` = −KL, `D`, `D2` = the λ terms):

# %%
terms = {
    name: {
        site: float(value)
        for site, value in bound_terms(
            jax.random.PRNGKey(0),
            {k: jnp.asarray(v) for k, v in fits[name].params.items()},
            dp.models.dgpirl,
            PaperGuide(dp.models.dgpirl),
            X,
            mdp,
            demos,
            **VARIANTS[name],
        ).items()
    }
    for name in ("layers=(4,)", "layers=(6, 4)")
}
pd.DataFrame(terms).round(1)


# %% [markdown]
# The learned rewards, standardised (IRL fixes a reward only up to a shift, and
# EVD's greedy planner ignores scale):


# %%
def standardise(r):
    r = np.asarray(r, dtype=float)
    return (r - r.mean()) / max(r.std(), 1e-12)


rewards = {"truth": world.reward}
rewards.update({name: predict_reward(res, X, mdp) for name, res in fits.items()})
rewards["Matérn GPIRL"] = scratch.reward
rewards["Matérn DGP-IRL"] = predict_reward(matern_dgp, X, mdp)
dp.plotting.plot_rewards(world, {k: standardise(v) for k, v in rewards.items()}, ncols=3)

# %% [markdown]
# What to look for: on object world the reward is a function of two distances, so
# one latent layer already has what it needs, and extra width or depth mostly adds
# parameters. Read the held-out log-likelihood and the EVDs, not the objective. In
# the stored run the recommended setting explains the held-out demonstrations best
# (−0.99 per step; the wider, deeper and input-connected-wide variants −1.02 to
# −1.05); the deeper stack has the lowest training EVD (1.4 against 1.7-3.1 for
# the other DGP-IRL variants), within what one seed can tell apart; learning the
# kernel hyperparameters fits the demonstrations worse (−1.18) at 2.1 times the
# cost. The Matérn latent layer, fitted with the paper's family, explains the
# held-out demonstrations less well than the recommended squared exponential
# (−1.075 against −0.992; training EVD 2.5 against 1.9) but has the lowest
# transfer EVD of all (10.6; the deeper stack has the highest of the DGP-IRL
# variants, 28.2). This transfer world is the first of the quickstart's three and
# the hardest of them for the recommended fit (16.3 against 2.7 and 13.7; a
# constant reward averages 42 over the three), and the models here spread from
# 10.6 to 37.1 on it, so one world and one seed do not rank the kernels;
# `dgpirl-ppl sweep` runs the protocol over restarts and worlds. `dgpirl` offers
# only the ARD SE family; another kernel means writing the model from the blocks,
# as above, and keeps `PaperGuide` and `PaperBound`.
