"""Fitting the force model to insertion runs, and judging a fit by how it ranks shearing depths.

- :mod:`.rundata`: the insertion-run format (``needle-ompl/run``): commanded segments with their
  rotation state, force samples by depth, labelled shearing depth; loading and validation.
- :mod:`.gelbench`: SYNTHETIC gel-phantom runs generated from known parameters.
- :mod:`.least_squares`: what the fits share: parameters in log space, bounds, the TRF solve.
- :mod:`.force_fit`: the fit by measured insertion force (and ``f_shear`` from the labels).
- :mod:`.shear_fit`: the fit by labelled shearing depth (closed-form predicted depths).
- :mod:`.peak_curve`: the running peak f_perp against tip depth, with its jumps at joins.
- :mod:`.depth_likelihood`: a labelled shearing depth's likelihood under a log-normal threshold
  (interval-censored at jumps, the label's error integrated).
- :mod:`.shear_probability`: the threshold's distribution by maximum likelihood.
- :mod:`.methods`: :func:`~.methods.fit`, the fit a command names by method and model.
- :mod:`.ranking`: the similarity-weighted Kendall tau_D and its permutation p-value.
- :mod:`.dataset_study`: tau_D against the fitting-set size (the paper's fig:multifit-tau).
"""
