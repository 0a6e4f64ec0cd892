"""The models' distributions check their arguments exactly as NumPyro's do."""

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest

from dgpirl_ppl import distributions as D

L_OK = np.array([[1.0, 0.0], [0.5, 2.0]])
CASES = [
    # (ours, NumPyro's, arguments)
    (D.Normal, dist.Normal, dict(loc=np.zeros(3), scale=np.ones(3))),
    (D.Normal, dist.Normal, dict(loc=np.zeros(3), scale=np.array([1.0, -1.0, 1.0]))),
    (D.Normal, dist.Normal, dict(loc=np.array([0.0, np.inf]), scale=1.0)),
    (D.MultivariateNormal, dist.MultivariateNormal, dict(loc=np.zeros(2), scale_tril=L_OK)),
    (D.MultivariateNormal, dist.MultivariateNormal, dict(loc=np.zeros(2), scale_tril=L_OK.T)),
    (D.InducingGaussian, dist.MultivariateNormal, dict(loc=np.zeros((3, 2)), scale_tril=L_OK)),
    (D.InducingGaussian, dist.MultivariateNormal, dict(loc=np.zeros((3, 2)), scale_tril=-L_OK)),
]


def _raises(cls, **kwargs) -> bool:
    try:
        cls(**{k: jnp.asarray(v) for k, v in kwargs.items()}, validate_args=True)
    except ValueError:
        return True
    return False


@pytest.mark.parametrize("ours, theirs, kwargs", CASES)
def test_the_same_verdict_as_numpyro(ours, theirs, kwargs):
    assert _raises(ours, **kwargs) == _raises(theirs, **kwargs)


def test_invalid_arguments_are_named():
    with pytest.raises(ValueError, match="InducingGaussian distribution got invalid scale_tril"):
        D.InducingGaussian(jnp.zeros((3, 2)), L_OK.T, validate_args=True)
    with pytest.raises(ValueError, match="LayerConditional distribution got invalid marginal"):
        D.LayerConditional(
            jnp.zeros((4, 2)), jnp.ones((4, 1)), jnp.zeros((4, 2)), -jnp.ones((4, 2)),
            validate_args=True,
        )  # fmt: skip


def test_traced_arguments_are_not_checked_and_densities_are_numpyros():
    x = jnp.array([0.3, -1.2])

    def ours(scale_tril):
        return D.MultivariateNormal(
            jnp.zeros(2), scale_tril=scale_tril, validate_args=True
        ).log_prob(x)

    def theirs(scale_tril):
        return dist.MultivariateNormal(jnp.zeros(2), scale_tril=scale_tril).log_prob(x)

    # an invalid factor passes under jit (no error), as NumPyro lets it pass
    bad = jnp.asarray(-L_OK)
    np.testing.assert_equal(np.asarray(jax.jit(ours)(bad)), np.asarray(jax.jit(theirs)(bad)))
    assert float(jax.jit(ours)(jnp.asarray(L_OK))) == float(jax.jit(theirs)(jnp.asarray(L_OK)))
    assert float(ours(jnp.asarray(L_OK))) == float(theirs(jnp.asarray(L_OK)))
