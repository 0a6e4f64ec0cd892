"""The SVI engine: :func:`~dgpirl_ppl.inference.fit` (fit.py) and
:func:`~dgpirl_ppl.inference.fit_batch` (batch.py, scheduling.py), their
restarts and starts (restarts.py, restart_sets.py, _starts.py,
initialization.py), the compiled chunk of safe steps (_steps.py, _compiled.py),
the optimisers (optimizers.py), BLAS threads (_threads.py), the result
(result.py), and GPIRL's toolkit scheme (gpirl_scheme.py).

Builds on :mod:`~dgpirl_ppl.inference.variational`; the posteriors build on it.
The public names are those of :mod:`dgpirl_ppl.inference`.
"""
