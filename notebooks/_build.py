"""Write the user-facing notebooks from the cells below, then run them to store their outputs.

The notebooks are generated: edit the cells here, not the ``.ipynb`` files, and
rebuild::

    python notebooks/_build.py                # write all five, execute at full size
    python notebooks/_build.py 03 05          # only the notebooks whose names start so
    python notebooks/_build.py --no-execute   # write without outputs
    python notebooks/_build.py --small        # execute with DGPIRL_SMALL=1 (a quick
                                              # check; do not commit these outputs)

Execution uses a kernel for the interpreter running this script (a kernelspec
written for ``sys.executable`` into a temporary folder), so it does not depend
on which ``python3`` kernelspec happens to be installed. The test suite
(``tests/test_notebooks.py``) executes the stored notebooks the same way, with
``DGPIRL_SMALL=1``.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import nbformat
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

HERE = Path(__file__).resolve().parent
#: Seconds a cell may run at full size before execution is abandoned.
CELL_TIMEOUT = 1800


def md(text: str):
    return new_markdown_cell(textwrap.dedent(text).strip())


def code(text: str):
    return new_code_cell(textwrap.dedent(text).strip())


def setup(sizes: str, stdlib: tuple = (), third_party: tuple = (), first_party: tuple = ()):
    """The first code cell: the small-size switch, float64, imports, plot settings, sizes.

    ``stdlib``, ``third_party`` and ``first_party`` are extra import lines (kept sorted,
    as ruff's isort wants them).
    """
    std = sorted({"import os", "import time", "import warnings", *stdlib}, key=_import_key)
    third = sorted(
        {
            "import matplotlib as mpl",
            "import matplotlib.pyplot as plt",
            "import numpy as np",
            "import optax",
            *third_party,
        },
        key=_import_key,
    )
    first = sorted({"import dgpirl_ppl as dp", *first_party}, key=_import_key)
    blocks = [
        "\n".join(std)
        + '\n\nwarnings.filterwarnings("ignore", message="IProgress not found")  # tqdm, no ipywidgets',
        'SMALL = os.environ.get("DGPIRL_SMALL") == "1"  # a quick run on tiny worlds (the tests)',
        "import jax",
        'jax.config.update("jax_enable_x64", True)',
        "\n".join(third) + "\n\n" + "\n".join(first),
        '%matplotlib inline\n%config InlineBackend.figure_format = "png"\n'
        'mpl.rcParams["figure.dpi"] = 72',
        textwrap.dedent(sizes).strip()
        + '\nprint("quick run (DGPIRL_SMALL=1)" if SMALL else "full run")',
    ]
    return new_code_cell("\n\n".join(blocks))


def _import_key(line: str) -> tuple:
    # isort's order within a section: "import x" before "from x import y", then by module.
    return (line.startswith("from "), line.split()[1].lower())


FLOAT64 = (
    "We switch JAX to float64 first. That is a choice for your own session: the "
    "GP algebra (Cholesky factors of kernel matrices with a jitter of 1e-6 of the "
    "kernel variance) is reliable in float64, and the library never flips this "
    "global switch behind your back."
)

SMALL_NOTE = (
    "`DGPIRL_SMALL=1` in the environment runs everything on tiny worlds with few "
    "steps (the test suite does this); the stored outputs come from the full run."
)

# --------------------------------------------------------------------------------------
# 01 quickstart
# --------------------------------------------------------------------------------------
QUICKSTART = [
    md(
        f"""
        # Quickstart: DGP-IRL on object world

        The whole loop once: build an object world, sample demonstrations from an expert,
        fit the DGP-IRL reward model (Jin, Damianou, Abbeel & Spanos, UAI 2017) with the
        paper's variational family and its exact lower bound, compare the learned reward
        with the true one, score it by expected value difference (EVD) on the training
        world and on fresh transfer worlds, and put it next to MaxEnt IRL and GPIRL.

        {FLOAT64} {SMALL_NOTE}
        """
    ),
    setup(
        """
        SIZE = 8 if SMALL else 16  # grid side n: S = n * n states
        NUM_DEMOS = 16 if SMALL else 32  # demonstrations of 8 steps
        STEPS = 60 if SMALL else 500  # optimisation steps per fit
        NUM_TRANSFER = 1 if SMALL else 3  # fresh worlds for the transfer EVD
        """,
        stdlib=["import functools"],
        third_party=["import pandas as pd"],
    ),
    md(
        """
        ## The world

        Object world (Levine, Popović & Koltun 2011): an n×n grid with five actions
        (stay, four moves); the intended move happens with probability 0.7, otherwise one
        of the other four; discount 0.9. About 5% of the cells hold an object with one of
        two primary colours and one of two secondary colours. A state's features are its
        four Euclidean distances to the nearest object of each colour. The true reward
        (×5) is +1 within distance 3 of primary colour 1 *and* distance 2 of primary
        colour 2, −2 within distance 3 of primary colour 1 otherwise, 0 elsewhere: a
        logical combination of thresholds, which no linear function of the distances
        represents.
        """
    ),
    code(
        """
        world = dp.worlds.objectworld(size=SIZE, seed=0)
        print(world)
        dp.plotting.plot_reward(world, title="true reward").figure
        """
    ),
    md(
        """
        Grey levels are the reward (white high, black low); each object is a dot with its
        primary colour outside (blue = 1, red = 2) and its secondary colour inside.

        ## Demonstrations

        The expert acts with the MaxEnt soft-optimal policy of the true reward,
        π(a|s) = exp(Q(s,a) − V(s)) from soft value iteration, through the noisy
        dynamics, from uniformly random start states. `world.sample_demonstrations`
        returns a `Demonstrations` container of (N, T) state and action arrays.
        """
    ),
    code(
        """
        demos = world.sample_demonstrations(jax.random.PRNGKey(0), num=NUM_DEMOS, length=8)
        print(demos)
        visits = np.bincount(np.asarray(demos.states).ravel(), minlength=world.num_states)
        print(f"{(visits > 0).sum()} of {world.num_states} states visited at least once")
        """
    ),
    md(
        r"""
        ## Model, guide and bound

        `dp.models.dgpirl` is a NumPyro program (the paper's eq. 5). With one latent
        layer of width m₁ (`layers=(m1,)`) its sites are

        | site | shape | distribution |
        |---|---|---|
        | `V` | (m₁, K) | rows v^m ~ N(0, K_WW) at K inducing states W (a subset of the features) |
        | `B` | (S, m₁) | b^m ~ N(A v^m, Σ_B), A = K_XW K_WW⁻¹, Σ_B the FITC diagonal |
        | `D` | (S, m₁) | D = B + N(0, λ⁻¹ I): the states' latent representation |
        | `f` | (K,) | f ~ N(0, K_ZZ) at learned inducing inputs Z in the latent space |
        | `reward` | (S,) | deterministic, r = K_DZ K_ZZ⁻¹ f |
        | `demos` | (N, T, 2) | MaxEnt-IRL likelihood, one trajectory per event |

        We fit the library's recommended setting (what `run_method("dgpirl")` uses):
        `layers=(2,)` and `input_connected=True`, which hands the reward GP the
        features next to the latent layer, [D, X], so Z lives in those m₁ + 4
        dimensions. The reward can then use a raw distance where the two latent
        dimensions blur it.

        `PaperGuide` is the paper's variational family (eq. 7): q(f) = δ(f̃),
        q(v^m) = N(ṽ^m, G), q(B) = p(B | V, X), q(D) = δ(A Ṽ), with
        G = (K_WW⁻¹ + λ AᵀA)⁻¹ in closed form. Under it `PaperBound` is the exact,
        deterministic objective

        $$
        \mathcal L = \log p(\mathcal M \mid r(A\tilde V, \tilde f)) + \log N(\tilde f \mid 0, K_{ZZ})
        - \sum_m \mathrm{KL}\big(N(\tilde v^m, G) \,\|\, N(0, K_{WW})\big)
        - \tfrac{\lambda}{2} \sum_m \mathrm{tr}\big(\Sigma_B + A G A^\top\big)
        - \tfrac{S m_1}{2} \log \tfrac{2\pi}{\lambda},
        $$

        and `fit` minimises −𝓛 with Adam. As in the authors' code, the kernel
        hyperparameters, W and λ stay at data-driven values (frozen parameters); ṽ, f̃
        and Z are learned.
        """
    ),
    code(
        """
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
        """
    ),
    md(
        """
        The trace is −𝓛 at each step; it should flatten out. `result.params` holds the
        learned ṽ (`paper_V_loc`), f̃ (`paper_f_loc`) and Z, and the frozen data-driven
        constants (W, kernel defaults, λ), so the fit can be applied to other worlds.
        """
    ),
    code(
        """
        {name: value.shape for name, value in result.params.items()}
        """
    ),
    md(
        """
        ## The learned reward

        `predict_reward` runs the model at the guide's point values, D̃ = A ṽ and
        r = K_{D̃Z} K_ZZ⁻¹ f̃. IRL identifies a reward only up to transformations that
        leave the behaviour unchanged (a constant shift at least; the greedy planner used
        by EVD also ignores scale), so we standardise each reward before drawing it on a
        shared scale.
        """
    ),
    code(
        """
        def standardise(r):
            r = np.asarray(r, dtype=float)
            return (r - r.mean()) / max(r.std(), 1e-12)


        reward = predict_reward(result, world.features, world.mdp)
        dp.plotting.plot_rewards(
            world, {"truth": standardise(world.reward), "DGP-IRL": standardise(reward)}
        )
        """
    ),
    md(
        """
        ## Expected value difference, training and transfer

        EVD = Σ_s D_π*(s) r(s) − Σ_s D_π̂(s) r(s): the true reward lost by acting greedily
        on the learned reward instead of the true one, with discounted state occupancies
        D from a uniform start (π* optimal for the truth, π̂ for the learned reward).
        0 is perfect.

        *Transfer* applies the fitted model to fresh worlds, built with other seeds, that
        it has never seen demonstrations in: `predict_reward(result, new.features,
        new.mdp)` computes the paper's D* = K_{X*W} K_WW⁻¹ ṽ and r* = K_{D*Z} K_ZZ⁻¹ f̃ on
        the new states. This tests whether the model learned the reward as a function of
        the features rather than a map of the training grid.
        """
    ),
    code(
        """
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
        """
    ),
    md(
        """
        ## Against MaxEnt and GPIRL

        `dp.experiments.run_method` fits any method with its recommended settings and
        returns the reward, a `predict` for new worlds and the wall time:

        * `"maxent"`: MaxEnt IRL, a linear reward r = Xw (MAP, Gaussian prior on w);
        * `"gpirl"`: GPIRL, a GP reward over the features, r = K_Xu K_uu⁻¹ u, fitted as the
          original toolkit fits it (MAP over the inducing rewards u and the kernel
          hyperparameters by the toolkit's L-BFGS, here from 10 random starts, twice
          the toolkit's 5);
        * `"dgpirl"`: the fit above (the same settings: 500 steps of Adam at 0.05,
          `layers=(2,)`, input-connected).

        Seconds include JAX compilation, which dominates on worlds this small.
        """
    ),
    code(
        """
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
        """
    ),
    code(
        """
        dp.plotting.plot_rewards(world, learned, ncols=4)
        """
    ),
    md(
        """
        What to look for: MaxEnt's linear reward can only tilt the map along the
        distances; it cannot carve out the "near colour 1 *and* near colour 2" region, so
        its EVD stays high. The GP models represent it; DGP-IRL learns a latent
        representation D in which the reward is simple (notebook 05 shows this on binary
        world). Here both GP models fit the training world well, DGP-IRL slightly better
        than GPIRL (1.82 against 2.11 training EVD). Transfer is where one run says
        little: the EVD printed above moves by an order of magnitude from one fresh world
        to the next, so a mean over three worlds does not rank the two GP models. The
        protocol with restarts, several demonstration counts and fresh worlds per restart
        is `dgpirl-ppl sweep`; `REPRODUCTION.md` has its numbers, and every method beside
        the original MATLAB code on the original's own 32×32 runs.

        Next: `02_model_variants` (deeper stacks, input-connected layers, other kernels, a
        model of your own), `03_inference_schemes` (the same model under other guides,
        Laplace and NUTS), `04_posterior_diagnostics` (ArviZ), `05_latent_space` (the
        paper's Figure 5).
        """
    ),
]


# --------------------------------------------------------------------------------------
# 02 model variants
# --------------------------------------------------------------------------------------
VARIANTS = [
    md(
        f"""
        # Model variants: deeper, input-connected, another kernel, your own model

        A reward model is a NumPyro program, so a variant is either an argument of
        `dp.models.dgpirl` or a short function of your own. This notebook fits the
        recommended setting (one latent layer of width 2, input-connected; what
        `run_method("dgpirl")` uses), a wider layer, a deeper stack, an
        input-connected wide layer and a layer with learned kernel hyperparameters,
        then writes a GP reward model with a Matérn
        kernel from scratch out of the library's likelihood and GP pieces, and compares
        them by their objectives, the log-likelihood of held-out demonstrations, and
        training and transfer EVD.

        {FLOAT64} {SMALL_NOTE}
        """
    ),
    setup(
        """
        SIZE = 8 if SMALL else 16
        NUM_DEMOS = 16 if SMALL else 32
        STEPS = 60 if SMALL else 500
        """,
        third_party=[
            "import jax.numpy as jnp",
            "import numpyro",
            "import numpyro.distributions as dist",
            "import pandas as pd",
            "from numpyro.infer.autoguide import AutoDelta",
        ],
        first_party=[
            "from dgpirl_ppl import gp",
            "from dgpirl_ppl.experiments import run_method",
            "from dgpirl_ppl.inference import PaperBound, PaperGuide, bound_terms, fit, predict_reward",
        ],
    ),
    md(
        """
        One object world for training, demonstrations in it, a second batch of
        demonstrations from the same expert held out for evaluation, and one fresh world
        for transfer (see `01_quickstart` for the benchmark).
        """
    ),
    code(
        """
        world = dp.worlds.objectworld(size=SIZE, seed=0)
        new = dp.worlds.objectworld(size=SIZE, seed=1)
        demos = world.sample_demonstrations(jax.random.PRNGKey(0), num=NUM_DEMOS, length=8)
        held_out = world.sample_demonstrations(jax.random.PRNGKey(1), num=64, length=8)
        X, mdp = world.features, world.mdp
        print(world, demos, held_out, sep="\\n")
        """
    ),
    md(
        """
        ## Variants as arguments

        `dgpirl`'s options change the program, not a configuration file:

        * `layers=(6, 4)` stacks a second latent layer on the first: sites `V2`, `B2`,
          `D2`, whose inducing inputs live in the first layer's latent space (learned);
          the reward GP then reads `D2`. Any depth works, and `PaperGuide` builds the
          paper's family for each layer.
        * `input_connected=True` appends the inputs X to the last latent layer before
          the reward GP (the paper's input-connected deep GP), so the reward can use the
          raw features where the latent layer loses them.
        * `learn_kernel=True, noise=False`: the plain ARD squared-exponential kernel
          (without the toolkit's uniform-noise variant), with variance and inverse squared
          lengthscales latent under log-normal priors centred on the data-driven values
          (`PaperGuide` puts point masses on them). The prior is what keeps
          log N(f̃ | 0, K_ZZ) from growing without bound as the kernel collapses.

        A trace of the deeper model shows its sites:
        """
    ),
    code(
        """
        deep_trace = numpyro.handlers.trace(numpyro.handlers.seed(dp.models.dgpirl, 0)).get_trace(
            X, mdp, demos, layers=(6, 4)
        )
        {name: site["value"].shape for name, site in deep_trace.items() if site["type"] == "sample"}
        """
    ),
    code(
        """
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
        """
    ),
    md(
        r"""
        ## A model from scratch

        The same conventions make a model of your own a drop-in: a function
        `model(features, mdp, demos=None, **options)` that records
        `numpyro.deterministic("reward", r)` and observes the demonstrations with
        `dp.MaxEntIRL` in a plate `"demonstrations"` (one trajectory per event, so
        per-demonstration log-likelihoods and simulation with `demos=None` work; use
        `dp.maxent_irl_factor` if you need neither). Data-driven constants are
        `numpyro.param`s behind `stop_gradient`, initialised from the training features
        and then frozen, so `predict_reward` on another world reuses the training values
        instead of recomputing them.

        Here: GPIRL with a Matérn-5/2 kernel instead of the squared exponential,
        k(x, x′) = β (1 + √5 ρ + 5ρ²/3) exp(−√5 ρ), ρ² = Σ_d Λ_d (x_d − x′_d)², in the
        toolkit's parameterisation by inverse squared lengthscales Λ, with log-normal
        priors on β and Λ and the DTC reward r = K_Xu K_uu⁻¹ u. The pieces from
        `dgpirl_ppl.gp`: `scaled_squared_distance`, `default_hyperparameters`,
        `add_jitter`, `cholesky`, `dtc_mean`, `select_inducing`.
        """
    ),
    code(
        """
        def matern52(x1, x2, variance, inv_lengthscales):
            rho = jnp.sqrt(gp.scaled_squared_distance(x1, x2, inv_lengthscales) + 1e-12)
            s = jnp.sqrt(5.0) * rho
            return variance * (1.0 + s + s**2 / 3.0) * jnp.exp(-s)


        def frozen(name, init):
            \"\"\"A parameter fixed at its first (training) value.\"\"\"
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
        """
    ),
    md(
        """
        `run_method` accepts the function as it accepts a method's name (a user model
        needs `guide=`); `AutoDelta` makes it a MAP fit over u, β and Λ, as GPIRL is.

        ## Comparison

        * **objective**: the fitted 𝓛 (−loss). For the DGP variants it is the paper's
          bound; for the Matérn model, with point masses everywhere, the log joint
          log p(demos, u, β, Λ) at the MAP point.
        * **log-lik (train / held-out)**: the MaxEnt-IRL log-likelihood per demonstrated
          step, log π(a|s) averaged, at the fitted reward, on the training demonstrations
          and on 64 fresh ones from the same expert. It is on the same scale for every
          model (−log 5 ≈ −1.61 is a uniform policy), so it is the fair model comparison
          here.
        * **EVD** on the training world and on the transfer world.
        """
    ),
    code(
        """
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
        pd.DataFrame(rows).set_index("model").round(3)
        """
    ),
    md(
        """
        Do not rank models by the objective column. Under the paper's family q(D) is a
        point mass, so each latent layer contributes the log density of D̃ under
        N(B, λ⁻¹ I) at its mean, a constant (S m/2) log(λ/2π) that grows with the layer's
        width and with λ = 50 / var(D_init), rather than an entropy; a deeper or wider
        stack can gain hundreds of nats from it without fitting the demonstrations any
        better. `bound_terms` splits the bound by site (`demos` = log-likelihood,
        `f` = log N(f̃ | 0, K_ZZ), `V`, `V2` = −KL, `D`, `D2` = the λ terms):
        """
    ),
    code(
        """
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
        """
    ),
    md(
        """
        The learned rewards, standardised (IRL fixes a reward only up to a shift, and
        EVD's greedy planner ignores scale):
        """
    ),
    code(
        """
        def standardise(r):
            r = np.asarray(r, dtype=float)
            return (r - r.mean()) / max(r.std(), 1e-12)


        rewards = {"truth": world.reward}
        rewards.update({name: predict_reward(res, X, mdp) for name, res in fits.items()})
        rewards["Matérn GPIRL"] = scratch.reward
        dp.plotting.plot_rewards(world, {k: standardise(v) for k, v in rewards.items()}, ncols=3)
        """
    ),
    md(
        """
        What to look for: on object world the reward is a function of two distances, so
        one latent layer already has what it needs, and extra width or depth mostly adds
        parameters. Read the held-out log-likelihood and the EVDs, not the objective. In
        the stored run the recommended setting explains the held-out demonstrations best
        (−0.98 per step; the wider, deeper and input-connected-wide variants −1.01 to
        −1.06); the deeper stack has the lowest training EVD (1.4 against 1.8-2.1),
        within what one seed can tell apart; learning the kernel hyperparameters fits
        the demonstrations worse (−1.20) at twice the cost. This transfer world is hard
        for every variant (EVD 23-36; it is the first of the quickstart's transfer
        worlds, where a constant reward averages 42 and DGP-IRL ranges from 2 to 27),
        and `dgpirl-ppl sweep` runs the protocol over restarts and worlds. `dgpirl`
        offers only the ARD SE family; another kernel family means writing the model,
        as above.
        """
    ),
]


# --------------------------------------------------------------------------------------
# 03 inference schemes
# --------------------------------------------------------------------------------------
SCHEMES = [
    md(
        f"""
        # One model, four inference schemes

        The DGP-IRL program is written once; the inference scheme is a separate choice.
        On a small object world we fit the same two-layer model with

        1. the paper's guide `PaperGuide` and its exact bound `PaperBound` (SVI, Adam);
        2. NumPyro's mean-field `AutoNormal` with the Monte-Carlo `Trace_ELBO`;
        3. a Laplace approximation (`laplace`: MAP by L-BFGS, then the inverse Hessian);
        4. NUTS (`run_nuts`), the asymptotically exact reference,

        and put the posterior mean and standard deviation of the reward side by side,
        with the wall time of each.

        {FLOAT64} {SMALL_NOTE}
        """
    ),
    setup(
        """
        SIZE, SEED = (5, 22) if SMALL else (6, 6)  # a small world with all three reward levels
        NUM_DEMOS = 8 if SMALL else 16
        SVI_STEPS = 100 if SMALL else 2000  # Adam steps
        LBFGS_STEPS = 100 if SMALL else 1000  # Laplace's MAP fit (stops early at convergence)
        NUTS_WARMUP, NUTS_SAMPLES, NUTS_CHAINS = (30, 30, 1) if SMALL else (400, 400, 2)
        NUM_DRAWS = 100 if SMALL else 800  # posterior draws from the approximations
        """,
        third_party=[
            "import pandas as pd",
            "from numpyro.infer import Trace_ELBO",
            "from numpyro.infer.autoguide import AutoNormal",
        ],
        first_party=[
            "from dgpirl_ppl.inference import (\n"
            "    PaperBound,\n"
            "    PaperGuide,\n"
            "    fit,\n"
            "    laplace,\n"
            "    run_nuts,\n"
            "    sample_posterior,\n"
            ")",
        ],
    ),
    md(
        """
        NUTS needs a model small enough to sample: a 6×6 world (5×5 in the quick run),
        one latent layer of width 2, and a fixed inducing set of every second state, so
        that every scheme sees exactly the same program (with the default inducing
        choice, K depends on which states were demonstrated). The latent dimension is
        m₁K (V) + 2 S m₁ (B, D) + K (f): a few hundred.
        """
    ),
    code(
        """
        world = dp.worlds.objectworld(size=SIZE, seed=SEED, placement_prob=0.1)
        demos = world.sample_demonstrations(jax.random.PRNGKey(0), num=NUM_DEMOS, length=8)
        X, mdp = world.features, world.mdp
        model = dp.models.dgpirl
        OPTIONS = dict(layers=(2,), inducing=np.arange(0, world.num_states, 2))
        K, m1 = len(OPTIONS["inducing"]), 2
        print(world, demos, sep="\\n")
        print(f"latent dimension: {m1 * K + 2 * world.num_states * m1 + K}")
        dp.plotting.plot_reward(world, title="true reward").figure
        """
    ),
    md(
        r"""
        ## 1. The paper's guide and bound

        q(f) = δ(f̃), q(v^m) = N(ṽ^m, G) with the closed-form G, q(B) = p(B | V, X),
        q(D) = δ(A Ṽ). `PaperBound` evaluates the bound exactly (no sampling), so plain
        Adam converges smoothly. The reward r = K_{D̃Z} K_ZZ⁻¹ f̃ depends only on the two
        point masses: **draws from this guide all give the same reward**. Its
        uncertainty lives in q(V), which enters the bound through the KL and trace terms
        but never reaches r. The standard deviation below is therefore zero: the paper's
        family is a point estimator of the reward.
        """
    ),
    code(
        """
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
        """
    ),
    md(
        """
        ## 2. AutoNormal with Trace_ELBO

        A mean-field Gaussian over every latent in the unconstrained space, V, B, D and f
        alike, fitted to the Monte-Carlo ELBO (one draw per step, so the loss is noisy and
        the learning rate lower). Because q(B) and q(D) are now free per-state Gaussians,
        uncertainty about D does reach the reward; mean-field families are known to
        underestimate posterior variance where latents are correlated, as B and D are.
        """
    ),
    code(
        """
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
        """
    ),
    md(
        """
        ## 3. Laplace

        `laplace` finds the MAP point of all latents (`AutoLaplaceApproximation`, whose
        loss is deterministic, so L-BFGS), takes the inverse Hessian of the negative log
        joint there as the covariance, and pushes Gaussian draws through the model for the
        reward. It is local: it sees the curvature at the mode and nothing of the
        posterior's shape away from it.
        """
    ),
    code(
        """
        t0 = time.perf_counter()
        lap = laplace(
            model, X, mdp, demos, steps=LBFGS_STEPS, num_samples=NUM_DRAWS, progress=False, **OPTIONS
        )
        results["Laplace"] = (lap.samples["reward"], time.perf_counter() - t0)
        print(lap.fit)
        """
    ),
    md(
        """
        ## 4. NUTS

        `run_nuts` runs NumPyro's NUTS on the unchanged program. Each leapfrog step solves
        the soft Bellman equation and its tangent system once (implicit differentiation),
        which is what limits NUTS to small worlds. For `dgpirl` the default
        `reparam="auto"` non-centres B and D (`LocScaleReparam`): D | B has precision
        λ = 50 / var(D_init), a narrow funnel in the centred form, and a unit Gaussian
        after the change of variables.
        """
    ),
    code(
        """
        t0 = time.perf_counter()
        nuts = run_nuts(
            model, X, mdp, demos,
            num_warmup=NUTS_WARMUP, num_samples=NUTS_SAMPLES, num_chains=NUTS_CHAINS,
            progress=False, **OPTIONS,
        )  # fmt: skip
        results["NUTS"] = (nuts.samples["reward"].reshape(-1, world.num_states), time.perf_counter() - t0)
        steps = nuts.extra_fields["num_steps"]
        print(
            f"{nuts.num_chains} chain(s) x {nuts.num_samples} draws, {nuts.chain_method}; "
            f"{steps.mean():.0f} leapfrog steps per draw, "
            f"{int(nuts.extra_fields['diverging'].sum())} divergences"
        )
        """
    ),
    md(
        """
        ## Side by side

        The table gives each scheme's wall time (compilation included: on a world this
        small it is most of the time for the SVI schemes), the EVD of its posterior-mean
        reward, and how far its mean and standard deviation are from NUTS's, averaged
        over states.
        """
    ),
    code(
        """
        ref_mean, ref_std = results["NUTS"][0].mean(0), results["NUTS"][0].std(0)
        rows = []
        for name, (draws, seconds) in results.items():
            mean, std = draws.mean(0), draws.std(0)
            rows.append(
                {
                    "scheme": name,
                    "seconds": seconds,
                    "EVD of mean": float(dp.expected_value_difference(mdp, world.reward, mean)),
                    "mean |Δ mean| vs NUTS": np.abs(mean - ref_mean).mean(),
                    "mean std": std.mean(),
                }
            )
        pd.DataFrame(rows).set_index("scheme").round(3)
        """
    ),
    md(
        """
        Posterior means on one colour scale (top) and posterior standard deviations on
        another (bottom). The means should agree where the demonstrations are
        informative; the standard deviations show what each family can express: zero for
        the paper's point-mass reward, typically too small for mean-field, the mode's
        curvature for Laplace, and for NUTS the reference, largest in states the
        demonstrations rarely visit.
        """
    ),
    code(
        """
        means = {name: draws.mean(0) for name, (draws, _) in results.items()}
        stds = {name: draws.std(0) for name, (draws, _) in results.items()}
        display(dp.plotting.plot_rewards(world, means))
        dp.plotting.plot_rewards(world, stds, cmap="magma", vmin=0.0)
        """
    ),
    code(
        """
        fig, axes = plt.subplots(1, 2, figsize=(8, 3.6), layout="constrained")
        for name in results:
            if name != "NUTS":
                axes[0].plot(ref_mean, means[name], "o", ms=4, label=name)
                axes[1].plot(ref_std, stds[name], "o", ms=4, label=name)
        for ax, what in zip(axes, ["mean", "std"], strict=True):
            lo, hi = ax.get_xlim()
            ax.plot([lo, hi], [lo, hi], "--", color="0.5", lw=1)
            ax.set_xlabel(f"NUTS posterior {what}")
            ax.set_ylabel(f"approximate posterior {what}")
        axes[0].legend(fontsize="small", frameon=False)
        plt.show()
        """
    ),
    md(
        """
        Reading the comparison: points on the diagonal agree with NUTS. The paper's
        guide is built for speed and transfer (its q(D) is recomputed on any new world's
        features) and gives a point reward; if you need calibrated reward uncertainty on a
        small world, sample with NUTS, and check an approximation against it before
        trusting its standard deviations (notebook 04 runs the diagnostics and a
        calibration check; `bench/calibration.py` repeats that check over worlds).
        """
    ),
]


# --------------------------------------------------------------------------------------
# 04 posterior diagnostics
# --------------------------------------------------------------------------------------
DIAGNOSTICS = [
    md(
        f"""
        # Posterior diagnostics with ArviZ

        NUTS on a small DGP-IRL model, then the checks a posterior deserves before it is
        believed: convergence (`az.summary`, R-hat, effective sample sizes, trace and rank
        plots), which demonstrations the posterior leans on (per-demonstration PSIS-LOO
        and its Pareto k), whether the fitted model reproduces the behaviour it was fitted
        to (posterior predictive demonstrations against the observed ones), where the
        reward is uncertain, and whether its credible intervals are calibrated.

        {FLOAT64} {SMALL_NOTE}
        """
    ),
    setup(
        """
        SIZE, SEED = (5, 22) if SMALL else (6, 6)
        NUM_DEMOS = 12 if SMALL else 16
        NUTS = dict(num_warmup=30, num_samples=30) if SMALL else dict(num_warmup=500, num_samples=500)
        NUM_CHAINS = 2  # R-hat compares chains: at least two
        """,
        third_party=[
            "import arviz as az",
            "import pandas as pd",
            "from numpyro.infer import Predictive",
        ],
        first_party=["from dgpirl_ppl.inference import run_nuts, to_inference_data"],
    ),
    md(
        """
        The world and model of `03_inference_schemes`: an object world, DGP-IRL with one
        latent layer of width 2 and every second state as an inducing state.
        """
    ),
    code(
        """
        world = dp.worlds.objectworld(size=SIZE, seed=SEED, placement_prob=0.1)
        demos = world.sample_demonstrations(jax.random.PRNGKey(0), num=NUM_DEMOS, length=8)
        X, mdp, n = world.features, world.mdp, world.shape[1]
        model = dp.models.dgpirl
        OPTIONS = dict(layers=(2,), inducing=np.arange(0, world.num_states, 2))

        nuts = run_nuts(model, X, mdp, demos, num_chains=NUM_CHAINS, progress=False, **NUTS, **OPTIONS)
        print(f"{nuts.num_chains} chains x {nuts.num_samples} draws: {nuts.seconds:.0f} s")
        """
    ),
    md(
        """
        `to_inference_data` converts the result: `posterior` holds every latent and the
        `reward` with dims (chain, draw, state); `log_likelihood` holds one MaxEnt-IRL
        log-likelihood per demonstration and draw (what LOO needs); `sample_stats` the
        NUTS diagnostics; `observed_data` the demonstrations as (demonstration, step,
        (state, action)) pairs.
        """
    ),
    code(
        """
        idata = to_inference_data(nuts)
        print(idata)
        {name: dict(var.sizes) for name, var in idata.posterior.data_vars.items()}
        """
    ),
    md(
        """
        ## Convergence

        `az.summary` for a few states: the highest and lowest true reward, and the least
        and most visited by the demonstrations. `r_hat` compares the chains (rank
        normalised, split); values above 1.01 mean the chains have not mixed. `ess_bulk`
        and `ess_tail` are effective sample sizes for the centre and the 5%/95% quantiles;
        below about 100 per chain the Monte-Carlo error of the summaries is large. (The
        quick run's 30 draws per chain are far too few: expect warnings there.)
        """
    ),
    code(
        """
        visits = np.bincount(np.asarray(demos.states).ravel(), minlength=world.num_states)
        order = np.argsort(world.reward, kind="stable")
        SHOW = list(dict.fromkeys([
            int(order[-1]), int(order[0]), int(np.argmin(visits)), int(np.argmax(visits))
        ]))  # fmt: skip
        az.summary(idata, var_names=["reward"], coords={"state": SHOW})
        """
    ),
    md(
        """
        Over all states and all latent sites, the worst R-hat and the smallest bulk ESS,
        with the sampler's own diagnostics: divergent transitions (the step size is too
        large for the local curvature: biased draws) and the tree depth (10 is NUTS's
        cap; hitting it means long, correlated trajectories).
        """
    ),
    code(
        """
        rhat, ess = az.rhat(idata), az.ess(idata, method="bulk")
        pd.DataFrame(
            {
                "max R-hat": {v: float(rhat[v].max()) for v in rhat.data_vars},
                "min bulk ESS": {v: float(ess[v].min()) for v in ess.data_vars},
            }
        ).round(3)
        """
    ),
    code(
        """
        stats = idata.sample_stats
        print(f"divergent transitions: {int(stats['diverging'].sum())}")
        depth = stats["tree_depth"].values
        print(f"tree depth: mean {depth.mean():.1f}, max {depth.max()}")
        print(f"step size per chain: {stats['step_size'].mean('draw').values.round(4).tolist()}")
        """
    ),
    md(
        """
        Trace plots (left: the per-chain marginal densities, right: the draws in order)
        should look like stationary noise with overlapping densities; rank plots
        (histograms of each chain's ranks among all draws) should be flat and alike
        across chains. A chain stuck in one region shows as a sloping or lopsided rank
        histogram long before the trace looks wrong.
        """
    ),
    code(
        """
        coords = {"state": SHOW[:3]}
        az.plot_trace(idata, var_names=["reward"], coords=coords, figsize=(8, 4.5), compact=False)
        plt.gcf().set_layout_engine("constrained")
        """
    ),
    code(
        """
        az.plot_rank(idata, var_names=["reward"], coords=coords, figsize=(9, 2.8))
        plt.gcf().set_layout_engine("constrained")
        """
    ),
    md(
        """
        ## Which demonstrations matter: PSIS-LOO

        `az.loo(idata, pointwise=True)` estimates, for every demonstration i, the
        log predictive density of that trajectory under the posterior fitted without it,
        by Pareto-smoothed importance sampling with weights 1 / p(demo_i | draw). The
        shape parameter k of the fitted Pareto tail says how far the posterior moves when
        demonstration i is left out: k < 0.7 and the estimate is reliable; k ≥ 0.7 marks
        an *influential* demonstration whose removal changes the posterior a lot (ArviZ
        warns; we silence the warning and look at k ourselves).
        """
    ),
    code(
        """
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            loo = az.loo(idata, pointwise=True)
        print(loo)
        k = loo.pareto_k.values
        """
    ),
    md(
        """
        A demonstration is influential when it is the only evidence about the states it
        visits. Its *novelty* is the fraction of its steps spent in states that no other
        demonstration visits; influential demonstrations tend to be novel ones (the
        correlation is printed below; with a dozen trajectories it is noisy). The map
        draws the three demonstrations with the largest k over the posterior-mean reward.
        """
    ),
    code(
        """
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
        """
    ),
    code(
        """
        reward_draws = idata.posterior["reward"].values.reshape(-1, world.num_states)
        ax = dp.plotting.plot_reward(world, reward_draws.mean(0), title="posterior mean")
        for rank, i in enumerate(np.argsort(-k)[:3]):
            ys, xs = np.divmod(S_demo[i], n)
            xs, ys = xs + 0.12 * (rank - 1), ys + 0.12 * (rank - 1)  # keep paths apart
            ax.plot(xs, ys, "-o", ms=3, lw=1.5, color=f"C{rank}", label=f"demo {i}: k = {k[i]:.2f}")
            ax.plot(xs[0], ys[0], "s", ms=7, color=f"C{rank}")
        ax.legend(loc="upper left", bbox_to_anchor=(1.25, 1.0), fontsize="small", frameon=False)
        ax.figure
        """
    ),
    md(
        """
        (Squares mark the start states; the paths are offset slightly so that they do not
        hide each other.)

        ## Posterior predictive demonstrations

        With `demos=None` the model *simulates* demonstrations: the `demos` site rolls
        the soft policy of the reward through the MDP from uniform start states, as the
        expert's were generated. `Predictive` with the NUTS draws of the latents gives one
        replicated set of demonstrations per draw. The statistic is the state-visitation
        count: a posterior that explains the behaviour reproduces the observed counts
        within its predictive spread.
        """
    ),
    code(
        """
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
        """
    ),
    code(
        """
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
        """
    ),
    md(
        """
        States far above the diagonal are visited more by the expert than the fitted
        reward explains (the posterior undervalues them); far below, the reverse. With a
        handful of trajectories the predictive intervals are wide, so this check detects
        gross misfit only.

        ## Where the reward is uncertain

        The posterior standard deviation of the reward is largest where the
        demonstrations say least: states never or rarely visited, and states whose
        features resemble no inducing state.
        """
    ),
    code(
        """
        std = reward_draws.std(0)
        display(dp.plotting.plot_reward_uncertainty(world, reward_draws.mean(0), std))
        fig, ax = plt.subplots(figsize=(4.2, 3.2), layout="constrained")
        ax.plot(visits + np.random.default_rng(0).uniform(-0.15, 0.15, visits.size), std, "o", ms=4)
        ax.set_xlabel("visits in the demonstrations")
        ax.set_ylabel("posterior std of the reward")
        plt.show()
        """
    ),
    md(
        """
        ## Calibration

        Are the 50% and 90% credible intervals right 50% and 90% of the time? Against the
        object world's reward the question is ill-posed (that reward is not a draw from
        the model's prior, and IRL fixes a reward only up to a shift). Simulation-based
        calibration asks it properly: draw a reward *from the model's prior* on a grid
        with random features, simulate demonstrations from it with the same model, infer
        the posterior by NUTS, and count how often the true reward lies in each central
        interval. This is one repetition of `bench/calibration.py` (which repeats it and
        compares the variational families); the states of one world are correlated, so a
        single repetition shows gross miscalibration only.
        """
    ),
    code(
        """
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
        """
    ),
    md(
        """
        Points below the diagonal are over-confident intervals, above it too wide ones.
        Exact inference is calibrated by construction, so a clear departure here points
        to unconverged chains (see the diagnostics above), not to the model.
        """
    ),
]


# --------------------------------------------------------------------------------------
# 05 latent space
# --------------------------------------------------------------------------------------
LATENT = [
    md(
        f"""
        # The latent space: the paper's Figure 5 on binary world

        Why a deep GP? In binary world the reward depends on the *number* of blue cells
        around a state, a function the input features encode only in a tangled way. This
        notebook fits DGP-IRL with a two-dimensional latent layer and draws the states
        twice: in (two dimensions of) the input space, and in the learned latent space D̃,
        coloured by the true reward. In the inputs the reward classes are mixed; in the
        latent space they separate.

        {FLOAT64} {SMALL_NOTE}
        """
    ),
    setup(
        """
        SIZE = 8 if SMALL else 16
        NUM_DEMOS = 32 if SMALL else 64
        STEPS = 60 if SMALL else 800
        """,
        third_party=["import pandas as pd"],
        first_party=[
            "from dgpirl_ppl.inference import PaperBound, PaperGuide, fit, point_values, predict_reward"
        ],
    ),
    md(
        """
        ## Binary world

        An n×n grid (object world's dynamics: five actions, intended move with
        probability 0.7, discount 0.9) in which each cell is blue or red with probability
        ½. A state's features are the colours of the nine cells of its 3×3 neighbourhood
        (1 = blue; 0 outside the grid). The reward (×5) is +1 where exactly four of the
        nine are blue, −1 where exactly five are, 0 otherwise.
        """
    ),
    code(
        """
        world = dp.worlds.binaryworld(size=SIZE, seed=0)
        X, mdp = world.features, world.mdp
        blue = X.sum(axis=1).astype(int)
        print(world)
        print(pd.crosstab(pd.Series(blue, name="blue cells"), pd.Series(world.reward, name="reward")).T)
        dp.plotting.plot_reward(world, title="true reward").figure
        """
    ),
    md(
        """
        The reward is a function of one number, the blue count c = Σ_j x_j, but not a
        monotone one: +5 at c = 4, −5 at c = 5, 0 on both sides. Two states whose
        neighbourhoods differ in a single cell sit at the smallest possible distance in
        feature space yet have counts one apart, which is often the difference between
        +5 and −5; and two states with the same count can differ in up to eight cells.
        A GP with a stationary kernel on X (GPIRL) correlates states by that Hamming
        distance, so it has to learn the reward of each neighbourhood pattern more or less
        separately.

        ## Fitting DGP-IRL with a 2-D latent layer

        `layers=(2,)`: one latent layer of width m₁ = 2, so D̃ can be drawn directly (for
        a wider layer, project D̃ onto its first two principal components, as
        `dgpirl-ppl`'s Figure-5 command does).
        """
    ),
    code(
        """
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
        """
    ),
    md(
        """
        `point_values` returns the guide's point estimate of every latent site on the
        world it is given, here the training world: ṽ, f̃ and D̃ = A ṽ (the paper's
        q(D)), an (S, 2) array. For the input space we take the first two principal
        components of the nine binary features, with a little jitter, since the binary
        features put many states on the same point.
        """
    ),
    code(
        """
        values = point_values(result.guide, result.params, X, mdp, None, **result.model_kwargs)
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
        """
    ),
    md(
        """
        On the left the three reward levels are interleaved everywhere: no smooth
        function of these coordinates (nor of the nine features themselves) separates
        them. On the right the latent layer has placed the +5 states (count 4) and the
        −5 states (count 5) apart from each other and from the 0 states, so the reward GP
        on top needs only a simple, smooth function of D̃.

        Coloured by the blue count instead, the latent coordinates turn out to be
        (close to) a function of the count, the quantity the reward is defined by and
        which no single input feature carries:
        """
    ),
    code(
        """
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
        """
    ),
    md(
        """
        A number for "separates": leave-one-out 5-nearest-neighbour accuracy of the
        reward class, by Euclidean distance in each representation. Predicting the
        majority class (0) everywhere scores the share of zero-reward states.
        """
    ),
    code(
        """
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
        """
    ),
    md(
        """
        Why the latent layer can do this and the inputs cannot: D̃ = K_XW K_WW⁻¹ ṽ is
        itself a GP of X, trained through the IRL likelihood, so it is free to bend the
        input space: it maps the many neighbourhood patterns with the same effect on the
        expert's behaviour to nearby latent points. The reward GP then works in a space
        where "similar" means "similarly rewarded", which is also what lets a fitted
        model transfer to new binary worlds, whose neighbourhood patterns it has
        partly never seen.
        """
    ),
]

NOTEBOOKS = {
    "01_quickstart.ipynb": QUICKSTART,
    "02_model_variants.ipynb": VARIANTS,
    "03_inference_schemes.ipynb": SCHEMES,
    "04_posterior_diagnostics.ipynb": DIAGNOSTICS,
    "05_latent_space.ipynb": LATENT,
}


# --------------------------------------------------------------------------------------
# writing and running
# --------------------------------------------------------------------------------------
def notebook(cells) -> nbformat.NotebookNode:
    nb = new_notebook(cells=list(cells))
    nb.metadata["kernelspec"] = {
        "name": "python3",
        "display_name": "Python 3 (ipykernel)",
        "language": "python",
    }
    nb.metadata["language_info"] = {"name": "python"}
    return nb


def kernel_manager(kernel_dir: str):
    """A KernelManager whose "python3" kernel is this interpreter (``sys.executable``)."""
    from ipykernel.kernelspec import write_kernel_spec
    from jupyter_client.kernelspec import KernelSpecManager
    from jupyter_client.manager import KernelManager

    if not (Path(kernel_dir) / "python3").exists():
        write_kernel_spec(Path(kernel_dir) / "python3")
    specs = KernelSpecManager(kernel_dirs=[kernel_dir], ensure_native_kernel=False)
    return KernelManager(kernel_name="python3", kernel_spec_manager=specs)


def execute(
    nb: nbformat.NotebookNode, kernel_dir: str, workdir: Path, timeout: int = CELL_TIMEOUT
) -> None:
    """Run ``nb`` in place with this interpreter's kernel; ``CellExecutionError`` on an error.

    The test suite calls this too (``tests/test_notebooks.py``), with a shorter timeout.
    """
    from nbclient import NotebookClient

    client = NotebookClient(
        nb,
        km=kernel_manager(kernel_dir),
        kernel_name="python3",
        timeout=timeout,
        record_timing=False,
        resources={"metadata": {"path": str(workdir)}},
    )
    client.execute()


def with_stored_outputs(nb, stored):
    """``nb``'s cells with the stored notebook's code cells (and outputs), which must match."""
    code_new = [c.source for c in nb.cells if c.cell_type == "code"]
    code_old = [c.source for c in stored.cells if c.cell_type == "code"]
    if code_new != code_old or len(nb.cells) != len(stored.cells):
        raise SystemExit("the code cells changed: execute the notebook instead of --markdown-only")
    for i, cell in enumerate(nb.cells):
        if cell.cell_type == "code":
            nb.cells[i] = stored.cells[i]
    return nb


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("only", nargs="*", help="build the notebooks whose names start with these")
    p.add_argument("--no-execute", action="store_true", help="write the cells without outputs")
    p.add_argument("--small", action="store_true", help="execute with DGPIRL_SMALL=1")
    p.add_argument(
        "--markdown-only",
        action="store_true",
        help="replace the markdown cells of the stored notebooks, keeping code and outputs",
    )
    args = p.parse_args(argv)
    names = [n for n in NOTEBOOKS if not args.only or any(n.startswith(o) for o in args.only)]
    if not names:
        raise SystemExit(f"no notebook matches {args.only}; have {sorted(NOTEBOOKS)}")
    if args.small:
        os.environ["DGPIRL_SMALL"] = "1"
    else:
        os.environ.pop("DGPIRL_SMALL", None)
    os.environ.setdefault("PYDEVD_DISABLE_FILE_VALIDATION", "1")
    with tempfile.TemporaryDirectory() as kernel_dir:
        for name in names:
            nb = notebook(NOTEBOOKS[name])
            t0 = time.perf_counter()
            path = HERE / name
            if args.markdown_only:
                nb = with_stored_outputs(nb, nbformat.read(path, as_version=4))
            elif not args.no_execute:
                execute(nb, kernel_dir, HERE)
            nbformat.write(nb, path)
            print(
                f"{name}: {time.perf_counter() - t0:.0f} s, {path.stat().st_size / 1024:.0f} KB",
                flush=True,
            )


if __name__ == "__main__":
    sys.exit(main())
