"""The colour an anatomical structure is drawn in (RGB 0-255, like the plans' colours).

**Rule.** A structure whose segmentation gives it a colour (a Slicer segment's colour, a
names file's colour; :attr:`needle_ompl.anatomy.structures.Structure.colour`, RGB in [0, 1])
keeps that colour. Otherwise its name chooses, by the first rule of :data:`CONVENTION` with a
case-insensitive substring in the name:

==========================================================================  ==========
substrings                                                                  colour
==========================================================================  ==========
artery, arteri, aorta                                                       red
vein, vena, portal                                                          blue
vessel                                                                      dark red
airway, trachea, bronch                                                     light cyan
nerve                                                                       yellow
bone, rib, vertebra, spine, sternum, scapula, clavic, skull, pelvis,        ivory
femur
==========================================================================  ==========

(vessel rules come first, so a "vertebral artery" is red and a "bronchial vein" blue; "clavic"
matches clavicle and TotalSegmentator's clavicula). Any
other structure takes the next colour of :data:`PALETTE`, in the order the structures are
given, so the colours are distinct (up to the palette's length, then it repeats) and the same
for the same list.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

RGB = tuple[int, int, int]

CONVENTION: tuple[tuple[tuple[str, ...], RGB], ...] = (
    (("artery", "arteri", "aorta"), (214, 39, 40)),
    (("vein", "vena", "portal"), (40, 90, 214)),
    (("vessel",), (139, 0, 0)),
    (("airway", "trachea", "bronch"), (160, 230, 240)),
    (("nerve",), (240, 210, 30)),
    (("bone", "rib", "vertebra", "spine", "sternum", "scapula", "clavic", "skull", "pelvis",
      "femur"), (240, 234, 214)),
)
"""(name substrings, colour) rules, tried in order (module docstring)."""

PALETTE: tuple[RGB, ...] = (
    (255, 127, 14), (148, 103, 189), (44, 160, 44), (140, 86, 75), (227, 119, 194),
    (188, 189, 34), (23, 190, 207), (127, 127, 127), (255, 187, 120), (152, 223, 138),
    (197, 176, 213), (196, 156, 148),
)
"""Colours of structures the rule does not name (Tableau-like, none of the convention's)."""


def conventional_colour(name: str) -> RGB | None:
    """The convention's colour for a structure called ``name``; None when no rule matches."""
    text = name.lower()
    for words, colour in CONVENTION:
        if any(w in text for w in words):
            return colour
    return None


def file_colour(colour: Sequence[float] | None) -> RGB | None:
    """A segmentation's own colour (RGB in [0, 1]) as RGB 0-255; None when absent or invalid."""
    if colour is None:
        return None
    try:
        rgb = [float(c) for c in colour][:3]
    except (TypeError, ValueError):
        return None
    if len(rgb) != 3 or not all(0.0 <= c <= 1.0 for c in rgb):
        return None
    return tuple(int(round(255 * c)) for c in rgb)  # type: ignore[return-value]


def structure_colours(structures: Sequence[Any]) -> list[RGB]:
    """The colour of each structure (anything with ``name`` and ``colour``), by the rule."""
    out: list[RGB] = []
    spare = 0
    for s in structures:
        colour = file_colour(getattr(s, "colour", None)) or conventional_colour(str(s.name))
        if colour is None:
            colour = PALETTE[spare % len(PALETTE)]
            spare += 1
        out.append(colour)
    return out
