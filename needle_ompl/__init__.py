"""needle-ompl: force-aware motion planning for bevel-tip steerable needles on OMPL.

The top of the package holds the force model (:mod:`.force`, :mod:`.params`), the needle's
geometry and paths (:mod:`.geometry`, :mod:`.path`), the world (:mod:`.scene`,
:mod:`.obstacles`, :mod:`.collision`, :mod:`.insertion`, :mod:`.tissue_field`), the OMPL
problem (:mod:`.space`, :mod:`.problem`, :mod:`.planning`, :mod:`.plugins`) and what a plan
passes close to (:mod:`.closest`); :mod:`.jit` starts numba for every compiled kernel. Sub-systems have
folders of their own: ``anatomy``, ``fitting``, ``studies``, ``simulation``, ``export``,
``viz`` and ``commands`` (the CLI); the plugins ``planners``, ``costs`` and ``scenes``.

Units everywhere outside the meshcat layer: mm, 1/mm, mN, mN/mm, radians, seconds.
"""

__version__ = "0.1.0"
