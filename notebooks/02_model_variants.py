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
# # Model variants: options of `dgpirl`, and models of your own
#
# A reward model is a NumPyro program, so a variant is either an option of the
# built-in `dgpirl` or a few lines of your own. This notebook first fits the
# built-in variants (the recommended setting, a wider layer, a deeper stack, the
# reward GP without the input connection, learned kernel hyperparameters) with
# `run_method("dgpirl", ...)`, then writes four models from the public blocks of
# `dgpirl_ppl.models` (see `docs/your_model.md`):
#
# 1. a deep GP with a Matérn-5/2 latent layer;
# 2. a three-layer stack with a different kernel in every layer, one of them a
#    kernel class written here;
# 3. the Matérn model with a learned rationality (the expert's inverse temperature);
# 4. MaxEnt IRL under a horseshoe prior (a built-in option, for comparison),
#
# and fits each with several inference schemes: the paper's guide and bound
# (where the program has latent layers), NumPyro's `AutoNormal`, the fast
# Laplace posterior at the fit, and NUTS on a small world. Every fit is scored by
# its expected value difference (EVD) on the training world and on a transfer
# world it has not seen.
#
# Float64 first, as in notebook 01 (the library never switches it itself). `DGPIRL_SMALL=1` runs everything on tiny worlds with few steps (the tests do); the stored outputs are the full run's.

# %%
import os
import warnings

warnings.filterwarnings("ignore", message="IProgress not found")  # tqdm, no ipywidgets

SMALL = os.environ.get("DGPIRL_SMALL") == "1"  # a quick run on tiny worlds (the tests)

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp
import matplotlib as mpl
import numpy as np
import numpyro
import numpyro.distributions as dist
import pandas as pd

import dgpirl_ppl as dp
from dgpirl_ppl import gp
from dgpirl_ppl.experiments import run_method
from dgpirl_ppl.inference import sample_posterior
from dgpirl_ppl.models import inducing_states, latent_layer, observe_demonstrations, reward_gp

# %matplotlib inline
# %config InlineBackend.figure_format = "png"
mpl.rcParams["figure.dpi"] = 72

SIZE = 5 if SMALL else 8  # the object world the SVI fits learn on
NUM_DEMOS = 12 if SMALL else 32
STEPS = 30 if SMALL else 500  # Adam steps of every SVI fit (run_method's default)
NUM_DRAWS = 50 if SMALL else 400  # posterior draws per reward
NUTS = dict(num_warmup=10, num_samples=10, num_chains=1) if SMALL else dict(
    num_warmup=50, num_samples=50, num_chains=2
)  # fmt: skip
print("quick run (DGPIRL_SMALL=1)" if SMALL else "full run")

# %% [markdown]
# One object world for training, demonstrations in it, a second batch of
# demonstrations from the same expert held out, and a fresh world for transfer
# (see `01_quickstart` for the benchmark). The EVD of a constant reward on each
# world sets the scale: a reward that teaches nothing scores that.

# %%
world = dp.worlds.objectworld(size=SIZE, seed=11)
new = dp.worlds.objectworld(size=SIZE, seed=15)
demos = world.sample_demonstrations(jax.random.PRNGKey(0), num=NUM_DEMOS, length=8)
held_out = world.sample_demonstrations(jax.random.PRNGKey(1), num=64, length=8)
X, mdp = world.features, world.mdp


def evd(w, reward):
    """EVD of the greedy policy of ``reward`` on world ``w`` (0: as good as the truth)."""
    return float(dp.expected_value_difference(w.mdp, w.reward, reward))


print(world, demos, sep="\n")
print(f"constant reward: EVD {evd(world, np.zeros(world.num_states)):.1f} on the training "
      f"world, {evd(new, np.zeros(new.num_states)):.1f} on the transfer world")  # fmt: skip

# %% [markdown]
# ## Variants as options of `dgpirl`
#
# `run_method("dgpirl", ...)` fits the recommended setting (one latent layer of
# width 2, the reward GP input-connected: it reads the latent coordinates D and
# the features X side by side) with the paper's guide and bound, 500 Adam steps at
# 0.05. Each option overrides its own key only:
#
# * `layers=(4,)`: a wider latent layer; `layers=(4, 2)`: a second layer on top
#   of the first (sites `V2`, `B2`, `D2`), whose inducing inputs live in the
#   first layer's latent space and are learned (on such a stack the reward GP's
#   inducing inputs are held at their start: `learn_reward_inducing`);
# * `input_connected=False`: the reward GP reads D alone;
# * `learn_kernel=True, noise=False`: the plain ARD squared exponential, with the
#   latent kernel's variance and inverse squared lengthscales latent under
#   log-normal priors centred on the data-driven values.
#
# Besides EVD, the table gives the MaxEnt log-likelihood per demonstrated step
# of 64 held-out demonstrations (−log 5 ≈ −1.61 is a uniform policy): on the same
# scale for every model, unlike the fits' objectives (the paper's bound gains a
# constant per latent dimension from its point-mass q(D), so it does not rank
# models).

# %%
VARIANTS = {
    "recommended": {},
    "layers=(4,)": dict(layers=(4,)),
    "layers=(4, 2)": dict(layers=(4, 2)),
    "not input-connected": dict(input_connected=False),
    "learned SE kernel": dict(learn_kernel=True, noise=False),
}
builtin = {}
for name, options in VARIANTS.items():
    builtin[name] = run_method("dgpirl", X, mdp, demos, steps=STEPS, **options)
    print(f"{name:>19}: {builtin[name].fit}")


def loglik_per_step(reward, d):
    return float(dp.maxent_log_likelihood(mdp, reward, d)) / int(np.sum(d.lengths))


pd.DataFrame(
    {
        name: {
            "EVD train": evd(world, rm.reward),
            "EVD transfer": evd(new, rm.predict(new.features)),
            "log-lik held-out": loglik_per_step(rm.reward, held_out),
            "seconds": rm.seconds,
        }
        for name, rm in builtin.items()
    }
).T.round(3)

# %% [markdown]
# Every fit above prints `converged=False`. That is the report of a fixed step
# budget, not a failure: the fit ran its 500 steps (`steps_run=[500]`), and at the
# end the relative change between the mean loss over the last 20 steps and over
# the 20 before was still above the tolerance 1e-4 (`fit`'s test when no `tol`
# is given, which never stops early). `run_method(..., tol=1e-4)` would stop
# once the test passes; `steps=` buys a longer run.
#
# ## Writing your own model
#
# A model is a function `model(features, mdp, demos=None)` that records
# `numpyro.deterministic("reward", r)` and observes the demonstrations. The
# blocks do the bookkeeping: `inducing_states` picks the inducing states as
# `dgpirl` does (every demonstrated state, topped up at random to 64),
# `latent_layer` makes one layer's sites V, B, D with `dgpirl`'s defaults (the
# kernel's hyperparameters from the inputs, λ, the PCA start), `reward_gp` the
# reward GP's site f and the reward, and `observe_demonstrations` the
# demonstrations' MaxEnt likelihood. Each block marks its sites, so `PaperGuide`
# reads the layers off a trace: no `Structure` declaration.
#
# `run_method` takes a program as it takes a method's name. Each model below is
# fitted twice on the training world:
#
# * with its default guide, **PaperGuide + PaperBound** for a program with latent
#   layers (`AutoDelta`, a MAP fit, for one without), and `posterior="auto"`: the
#   fast Laplace posterior at that fit (notebook 03): a Gaussian over the global
#   latents (V and f of a deep GP; for MaxEnt every latent, here the horseshoe's
#   scales and standardised weights) in the unconstrained space, every other
#   latent held at the fit's value, the reward linearised at the mode. `rm.reward` and `rm.predict` stay the fit's point reward;
#   `rm.sample` draws from the posterior;
# * with **AutoNormal** (`guide="autonormal"`): a mean-field Gaussian over every
#   latent (V, B, D, f, and β below) fitted to the Monte-Carlo ELBO; `rm.sample`
#   draws from it.
#
# A point scheme is scored by the reward it predicts (`rm.reward`,
# `rm.predict(new.features)`); a scheme with draws (`rm.sample(n)`, and
# `rm.sample(n, features=new.features)` on the transfer world) by its
# posterior-mean reward, and by the width of its 90% intervals: the mean over
# states of the interval of the centred reward (the reward minus its mean over
# states; the demonstrations cannot see a constant added to the reward, so its
# level is left to the prior and would dominate a raw width). Seconds are the
# fit's, plus the posterior's where there is one.


# %%
def interval_width(draws):
    """Mean over states of the 90% interval of the centred reward."""
    lo, hi = np.quantile(draws - draws.mean(1, keepdims=True), [0.05, 0.95], axis=0)
    return float(np.mean(hi - lo))


def row(variant, scheme, rm, w, w_new, draws=False):
    """A table row: EVD on the training world ``w`` and the transfer world ``w_new``."""
    if draws:
        train = rm.sample(NUM_DRAWS, seed=1)
        transfer = rm.sample(NUM_DRAWS, seed=1, features=w_new.features).mean(0)
        reward, width = train.mean(0), interval_width(train)
        seconds = rm.seconds + rm.posterior_seconds
    else:
        reward, transfer, width = rm.reward, rm.predict(w_new.features), np.nan
        seconds = rm.seconds
    return {
        "variant": variant,
        "scheme": scheme,
        "world": "{}x{}".format(*w.shape),
        "EVD train": evd(w, reward),
        "EVD transfer": evd(w_new, transfer),
        "90% width": width,
        "seconds": seconds,
        "converged": rm.fit.converged,
    }


def scheme_name(rm):
    guide = rm.options["guide"]
    return "PaperGuide + PaperBound" if guide == "PaperGuide" else guide


rows, fits = [], {}


def fit_schemes(variant, model, **options):
    """Fit ``model`` with its default guide (and the fast posterior) and with AutoNormal."""
    point = run_method(model, X, mdp, demos, steps=STEPS, posterior="auto", **options)
    auto = run_method(model, X, mdp, demos, steps=STEPS, guide="autonormal", **options)
    fits[variant] = point, auto
    scheme = scheme_name(point)
    rows.append(row(variant, scheme, point, world, new))
    rows.append(row(variant, f"{scheme} + fast posterior", point, world, new, draws=True))
    rows.append(row(variant, "AutoNormal", auto, world, new, draws=True))
    sites = ", ".join(point.posterior.info["laplace"]["sites"])
    print(f"{scheme}: {point.fit}\n  fast posterior over {sites}\nAutoNormal: {auto.fit}")
    return pd.DataFrame(rows[-3:]).drop(columns="variant").set_index("scheme").round(2)


# %% [markdown]
# ### 1. A Matérn-5/2 latent layer
#
# The recommended DGP-IRL with `gp.ARDMatern52` in its latent layer instead of
# the squared exponential:


# %%
def matern_dgp(features, mdp, demos=None):
    idx = inducing_states(features, demos)
    D = latent_layer(1, features, 2, inducing=idx, kernel=gp.ARDMatern52)  # sites V, B, D
    r = reward_gp(jnp.concatenate([D, jnp.asarray(features)], 1), inducing=idx)  # f, reward
    observe_demonstrations(r, mdp, demos)  # site "demos"


fit_schemes("Matérn DGP", matern_dgp)

# %% [markdown]
# Five lines. The same model written against the library before the blocks
# existed (this notebook's previous version) took 35 lines of model code: a PCA
# helper for ṽ's start (3 lines), a helper freezing a parameter at its first
# value (3), the program itself (25: the inducing inputs, the latent and reward
# kernels' data-driven hyperparameters and λ each computed and frozen by hand,
# and the plate of demonstrations written out), a `Structure` declaring the
# layer's sites to `PaperGuide` (3), and a line choosing the inducing states.
#
# ### 2. Three layers, a kernel each
#
# A kernel is any object with `kernel(x1, x2)`, `.gram(x)`, `.diag(x)` and a
# scalar `.variance`; a class whose constructor takes `(variance,
# inv_lengthscales)` is built with the data-driven defaults of the layer's
# inputs, as the library's are. Here a Matérn-3/2 written out, in the Matérn-5/2's
# parameterisation, and a stack of widths 3, 2, 2: Matérn-5/2 on the features, the
# toolkit's squared exponential (with its noise term, the default) on D1, the
# Matérn-3/2 on D2, and a plain squared exponential in the reward GP, which reads
# D3 and the features.


# %%
class Matern32:
    """k(x, x') = β (1 + √3 ρ) exp(−√3 ρ), ρ² = Σ_d Λ_d (x_d − x'_d)²."""

    def __init__(self, variance, inv_lengthscales):
        self.variance, self.inv_lengthscales = variance, inv_lengthscales

    def __call__(self, x1, x2=None):
        x2 = x1 if x2 is None else x2
        rho2 = gp.scaled_squared_distance(x1, x2, self.inv_lengthscales)
        s = jnp.sqrt(3.0 * jnp.maximum(rho2, 1e-12))  # a finite gradient at x1 = x2
        return self.variance * (1.0 + s) * jnp.exp(-s)

    def gram(self, x):
        return self(x, x)

    def diag(self, x):
        return jnp.full(x.shape[0], self.variance)


def three_layers(features, mdp, demos=None):
    idx = inducing_states(features, demos)
    D1 = latent_layer(1, features, 3, inducing=idx, kernel=gp.ARDMatern52)
    D2 = latent_layer(2, D1, 2, inducing=idx)  # the default: SE with the toolkit's noise
    D3 = latent_layer(3, D2, 2, inducing=idx, kernel=Matern32)
    r = reward_gp(jnp.concatenate([D3, jnp.asarray(features)], 1), inducing=idx, noise=False)
    observe_demonstrations(r, mdp, demos)


fit_schemes("three layers", three_layers)

# %% [markdown]
# ### 3. A learned rationality
#
# The expert's inverse temperature β scales the reward inside the soft policy,
# π(a | s) ∝ exp(β Q(s, a)). A log-normal site after the reward, passed to
# `observe_demonstrations`, makes it latent; `PaperGuide` gives it a point mass,
# `AutoNormal` a log-normal. (`run_method("dgpirl", ..., rationality="learned")`
# adds the same kind of site, named `"rationality"`, to the built-in model.)


# %%
def matern_dgp_beta(features, mdp, demos=None):
    idx = inducing_states(features, demos)
    D = latent_layer(1, features, 2, inducing=idx, kernel=gp.ARDMatern52)
    r = reward_gp(jnp.concatenate([D, jnp.asarray(features)], 1), inducing=idx)
    beta = numpyro.sample("beta", dist.LogNormal(0.0, 1.0))  # after the reward
    observe_demonstrations(r, mdp, demos, rationality=beta)


fit_schemes("Matérn DGP, learned β", matern_dgp_beta)

# %% [markdown]
# β as each scheme has it: PaperGuide's point value, and AutoNormal's posterior
# mean and 90% interval.

# %%
point, auto = fits["Matérn DGP, learned β"]
beta_paper = sample_posterior(point.fit, X, None, num_samples=1, seed=0)["beta"]
beta_auto = np.asarray(sample_posterior(auto.fit, X, None, num_samples=NUM_DRAWS, seed=0)["beta"])
print(f"PaperGuide: β = {float(beta_paper[0]):.2f}")
print(f"AutoNormal: β = {beta_auto.mean():.2f}, 90% interval "
      f"[{np.quantile(beta_auto, 0.05):.2f}, {np.quantile(beta_auto, 0.95):.2f}]")  # fmt: skip

# %% [markdown]
# ### 4. A horseshoe MaxEnt
#
# No program to write: `run_method("maxent", ..., prior="horseshoe")` puts a
# non-centred horseshoe on the linear reward's weights (global scale `w_tau`,
# local scales `w_lambda`, standardised weights `w_z`). It has no latent layer,
# so its default fit is `AutoDelta`.

# %%
fit_schemes("horseshoe MaxEnt", "maxent", prior="horseshoe")

# %% [markdown]
# ## NUTS on a small world
#
# `posterior="nuts"` runs NUTS on the fitted program (its parameters held at the
# fit's, the chains started at draws of the fast posterior). Each leapfrog step
# solves the soft Bellman equation, so it is for small worlds: here a 5×5 world
# with all three reward levels, a 5×5 transfer world, 16 demonstrations, and
# few draws (2 chains of 50 after 50 warm-up steps), for the Matérn DGP (its trees
# capped at depth 8, at most 255 leapfrog steps per draw, to bound the cost) and
# the horseshoe MaxEnt: a sketch of what NUTS gives, not a reference posterior
# (notebooks 03 and 04 run it long enough to check). The fit NUTS starts from is
# scored too, on the same worlds.

# %%
tiny = dp.worlds.objectworld(size=5, seed=22, placement_prob=0.1)
tiny_new = dp.worlds.objectworld(size=5, seed=5, placement_prob=0.1)
tiny_demos = tiny.sample_demonstrations(jax.random.PRNGKey(0), num=16, length=8)
print(f"constant reward: EVD {evd(tiny, np.zeros(25)):.1f} (training), "
      f"{evd(tiny_new, np.zeros(25)):.1f} (transfer)")  # fmt: skip
for variant, model, options, nuts in [
    ("Matérn DGP", matern_dgp, {}, dict(NUTS, max_tree_depth=8)),  # <= 255 leapfrog steps
    ("horseshoe MaxEnt", "maxent", dict(prior="horseshoe"), NUTS),
]:
    rm = run_method(model, tiny.features, tiny.mdp, tiny_demos, steps=STEPS, posterior="nuts",
                    posterior_options=nuts, **options)  # fmt: skip
    rows.append(row(variant, scheme_name(rm), rm, tiny, tiny_new))
    rows.append(row(variant, "NUTS", rm, tiny, tiny_new, draws=True))
    extra = rm.posterior.extra_fields
    diagnostics = dp.inference.identified_diagnostics(rm.posterior).loc["centred reward"]
    print(f"{variant}: {rm.fit}\n  NUTS: {extra['num_steps'].mean():.0f} leapfrog steps per "
          f"draw, {int(extra['diverging'].sum())} divergences; centred reward: largest R-hat "
          f"{diagnostics['max_r_hat']:.2f}, smallest bulk ESS {diagnostics['min_ess_bulk']:.0f}")  # fmt: skip

# %% [markdown]
# ## All together

# %%
pd.DataFrame(rows).set_index(["variant", "scheme"]).round(2)

# %% [markdown]
# One training world, one transfer world, one seed: differences of a few tenths
# in EVD are within what such a run can tell apart (`dgpirl-ppl sweep` repeats
# the protocol over worlds and restarts). What this run shows:
#
# * **Built-in variants.** All learn the training world (EVD 0.36 to 2.26, against
#   30.8 for a constant reward) and explain the held-out demonstrations about
#   equally well (−0.954 to −1.003 per step). Transfer spreads them more, from
#   5.86 (learned SE kernel) to 18.34 (`layers=(4,)`), against 43.9 for a
#   constant reward; the recommended setting gets 12.22. The best training EVD
#   (`layers=(4,)`, 0.357) has the worst transfer.
# * **The models written here do as well as the built-in ones.** With the
#   paper's guide the Matérn DGP, the three-layer stack and the learned-β model
#   reach training EVDs of 1.28, 1.03 and 1.32; the Matérn DGP transfers better
#   than the recommended setting (6.97 against 12.22), the three layers about as
#   well as the built-in variants (9.64).
# * **The horseshoe MaxEnt**, a linear reward, has the best transfer EVD of all
#   (5.73) and a training EVD (1.09) in the deep models' range; the plot below
#   shows its reward as a smooth gradient across the grid that does not carve out
#   the −10 block the deep models find.
# * **A learned rationality.** PaperGuide puts β at 3.70, AutoNormal at 1.30
#   (90% interval 1.10 to 1.51). The likelihood sees only β r, so β and the
#   reward's scale trade off, and the two schemes settle at different points of
#   that trade-off. The paper fit with β = 3.70 transfers worst of the paper fits
#   (27.08); its fast posterior, which holds β at that value, has a posterior-mean
#   reward that transfers much better (11.62).
# * **AutoNormal against the paper's guide.** For the three deep models
#   AutoNormal's training EVD is higher (1.50, 1.67, 1.63 against 1.28, 1.03,
#   1.32) and its intervals narrower than the fast posterior's (1.60, 1.55, 1.45
#   against 2.69, 3.83, 1.49): a mean-field Gaussian over every per-state B and D,
#   fitted to a noisy ELBO in 500 steps (its losses, the −ELBO, are on another
#   scale than PaperBound's and are not comparable).
# * **The fast posterior's mean is not uniformly better than the fit's point.**
#   On the training world it is lower for the Matérn DGP (1.11 against 1.28) and
#   the learned β (1.22 against 1.32), higher for the three layers (1.08 against
#   1.03) and the horseshoe (1.94 against 1.09); on the transfer world it is worse
#   for all but the learned β. For the three layers and the learned β,
#   `laplace_posterior` warned: its ten Newton steps ended off a mode (largest
#   gradient entries 12.1 and 15.8), so those two Gaussians sit where the 500-step
#   fits and the steps left them, a point roundoff can move. The horseshoe's is by far the widest (6.04, against
#   0.96 for AutoNormal): a Gaussian over the standardised weights and the
#   logarithms of the half-Cauchy scales, at the MAP point.
# * **NUTS, with this few draws, has not mixed**: for the centred reward the
#   largest R-hat is 1.10 (Matérn DGP) and 1.06 (horseshoe MaxEnt), the
#   smallest bulk ESS 19 and 24 of 100 draws, far from the usual R-hat ≤ 1.01;
#   the horseshoe's chains diverged once, and the Matérn DGP's trees used 251
#   of at most 255 leapfrog steps per draw on average. Its posterior means
#   transfer as the fits they start from (1.77 against 1.73, 0.83 against
#   0.83); on the training world they do worse (1.54 against 0.49 for the
#   Matérn DGP, 0.68 against 0.50 for the horseshoe), at far more seconds
#   than the fits (59 and 30 s against 7 and 4 s). Longer chains (notebooks 03 and 04) are what makes
#   NUTS the reference.
# * **`converged`.** Every SVI fit ran its 500 steps. The deep models' fits print
#   `converged=False`, as above: a fixed step budget, the loss still moving by more
#   than 1e-4 between the last two windows (and `run_method` warns where the loss
#   was still falling, with the steps to pass instead). The horseshoe's AutoDelta fits print
#   `converged=True`: its loss's relative change fell below 1e-4, and without `tol=`
#   the test is reported, not used to stop. A posterior row repeats its fit's.

# %% [markdown]
# The learned rewards on the training world, standardised (IRL fixes a reward
# only up to a shift, and EVD's greedy planner ignores its scale): the built-in
# variants, then the default-guide fits of the models written here. The deep models
# find the +5 region at the top and the −10 block below it; the horseshoe MaxEnt's
# linear reward falls off smoothly towards the bottom-left corner instead.


# %%
def standardise(r):
    r = np.asarray(r, dtype=float)
    return (r - r.mean()) / max(r.std(), 1e-12)


rewards = {"truth": world.reward}
rewards.update({name: rm.reward for name, rm in builtin.items()})
rewards.update({name: point.reward for name, (point, _) in fits.items()})
dp.plotting.plot_rewards(world, {k: standardise(v) for k, v in rewards.items()}, ncols=5)
