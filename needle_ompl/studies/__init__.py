"""Studies of many planning runs, and OMPL's benchmark tooling.

- :mod:`.jobs`: long runs of independent jobs: an append-only record file that an interrupt
  cannot tear, local worker processes or a Dask cluster (also used by the closed-loop
  simulations, :mod:`needle_ompl.simulation.study`).
- :mod:`.experiments`: the force planner against the length planner on sphere scenes or one
  scene file, parallel and resumable (``needle-ompl experiment``).
- :mod:`.analysis`: the paper's analysis of a study: success, force and length ratios.
- :mod:`.benchmark`: planners through ``ompl.tools.Benchmark`` (``needle-ompl bench``).
"""
