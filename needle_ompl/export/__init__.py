"""Plans sent back into 3D Slicer (``needle-ompl export``); units mm and mN/mm throughout.

- :mod:`.centreline`: a solved plan file checked and turned into what is exported: its
  centreline points (base to tip, the file's ``points``), their arc lengths and f_perp of the
  final needle shape, and the needle diameter.
- :mod:`.frames`: the coordinate system written (RAS, the project's world frame for image
  scenes, or LPS = diag(-1, -1, 1) RAS).
- :mod:`.slicer_markups`: the Slicer Markups JSON document (schema v1.0.3): a Curve with f_perp
  per control point as a measurement, and a Fiducial list with the insertion and target points.
- :mod:`.slicer_model`: the needle as a closed tube surface, legacy VTK or STL, with the
  ``SPACE=`` header tag Slicer reads the coordinate system from.
- :mod:`.files`: output names checked up front and every file written atomically.
"""
