"""Studies of many planning runs, and OMPL's benchmark tooling.

- :mod:`.jobs`: long runs of independent jobs: an append-only record file that an interrupt
  cannot tear, local worker processes or a Dask cluster (also used by the closed-loop
  simulations, :mod:`needle_ompl.studies.simulations`).
- :mod:`.experiments`: the force planner against the length planner on sphere scenes or one
  scene file, parallel and resumable (``needle-ompl experiment``).
- :mod:`.simulations`: closed-loop (or open-loop) insertions of many runs, parallel and
  resumable (``needle-ompl simulate``); :mod:`.simulation_views`: a simulation folder's plans
  and executed runs for the viewer (``view --simulation``).
- :mod:`.analysis`: the paper's analysis of a study: success, force and length ratios.
- :mod:`.benchmark`: planners through ``ompl.tools.Benchmark`` (``needle-ompl bench``).
"""
