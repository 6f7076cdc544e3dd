"""The surrogate model and what searches on it (docs/method.md §1, §5-6).

``kernels`` (the two-length-scale RBF kernel), ``priors`` (the physics priors ``T_model`` and
``φ`` and the cell they are identified from), ``surrogate`` (the two-kernel GPs with those
priors), ``posterior`` (the draws of its one-point posterior), ``acquisition`` (expected
improvement of the fused fitness and the search for its maximum) and ``search`` (the local
searches shared with the GA polish). Nothing here knows
about a campaign, a ledger or Ax's experiment.
"""
