"""The planning driver: a scene and an objective in, a plan out.

- :mod:`.planning`: Algorithm 1 around the inner planner (OMPL setup, seeds, the time budget,
  Ctrl-C), the plan file's dict (``plan``, ``plan_to_dict``);
- :mod:`.tree_pool`: search trees on every core sharing the best cost c_max;
- :mod:`.polisher`: refinement of the trees' plans, round after round, while they search;
- :mod:`.alternatives`: several distinct entries on the skin, each planned and ranked.
"""
