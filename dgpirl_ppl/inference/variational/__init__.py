"""The paper's variational family: :class:`~dgpirl_ppl.inference.PaperGuide`
(guides.py) and its exact lower bound :class:`~dgpirl_ppl.inference.PaperBound`
(bound.py).

Imports nothing from the other rooms of :mod:`dgpirl_ppl.inference`; the engine
and the posteriors build on it. The public names are those of
:mod:`dgpirl_ppl.inference`.
"""
