"""Fitting the force model to insertion runs, and judging a fit by how it ranks shearing depths.

- :mod:`.rundata`: the insertion-run format (``needle-ompl/run``): commanded segments with their
  rotation state, force samples by depth, labelled shearing depth; loading and validation.
- :mod:`.gelbench`: SYNTHETIC gel-phantom runs generated from known parameters.
- :mod:`.least_squares`: the fits by insertion force and by labelled shearing depth
  (trust-region reflective least squares) and the dataset-size study.
- :mod:`.ranking`: the similarity-weighted Kendall tau_D and its permutation p-value.
"""
