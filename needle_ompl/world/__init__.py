"""What a needle must keep clear of, and how near a plan passes.

- :mod:`.obstacles`: the obstacle shapes a scene file names, each with a signed clearance;
- :mod:`.collision`: collision worlds: is the swept needle tube free along an arc?
- :mod:`.closest`: a plan's closest approach to each obstacle and structure.
"""
