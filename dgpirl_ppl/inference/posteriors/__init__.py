"""Posteriors and what is read from them: NUTS and the Laplace approximation
(mcmc.py), the reward posterior at a fit (reward_posterior.py, laplace_guide.py,
reward_draws.py, point.py), draws and transfer (posterior.py, predict.py), and
ArviZ and the identified diagnostics (arviz_io.py, identified.py, _arviz.py).

Builds on :mod:`~dgpirl_ppl.inference.engine` and
:mod:`~dgpirl_ppl.inference.variational`. The public names are those of
:mod:`dgpirl_ppl.inference`.
"""
