"""Where a plan may start: a scene's insertion region (one interface, three kinds).

- :mod:`.insertion`: an insertion point, or a patch of the body surface around one;
- :mod:`.skin`: anywhere on the admissible skin of a body found in an image.
"""
