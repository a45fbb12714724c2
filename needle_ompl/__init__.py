"""needle-ompl: force-aware motion planning for bevel-tip steerable needles on OMPL.

Units everywhere outside the meshcat layer: mm, 1/mm, mN, mN/mm, radians, seconds.
"""

__version__ = "0.1.0"
