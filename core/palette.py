"""The colours of the segment types, one assignment for the TUI's plots and the report's figures.

Okabe and Ito's palette (colour-blind safe: the three stay apart for deuteranopes, protanopes and
tritanopes, and in grey): straights blue, clothoids orange, circle arcs reddish purple. Colours
are hex strings, which matplotlib and Rich take as they are (plotext: `rgb`)."""

from __future__ import annotations

# Okabe & Ito (2008), "Color Universal Design": the colours used here, by their names
OKABE_ITO = {"orange": "#E69F00", "sky blue": "#56B4E9", "bluish green": "#009E73",
             "yellow": "#F0E442", "blue": "#0072B2", "vermillion": "#D55E00",
             "reddish purple": "#CC79A7"}

SEGMENT_COLOUR_NAMES = {"straight": "blue", "clothoid": "orange", "circle": "reddish purple"}
SEGMENT_COLOURS = {kind: OKABE_ITO[name] for kind, name in SEGMENT_COLOUR_NAMES.items()}
OTHER_SEGMENT_COLOUR = "#999999"  # a segment type without a colour of its own


def segment_colour(kind: str) -> str:
    return SEGMENT_COLOURS.get(kind, OTHER_SEGMENT_COLOUR)


def rgb(colour: str) -> tuple[int, int, int]:
    """(r, g, b) of a "#RRGGBB" colour (plotext's form of a true colour)."""
    value = colour.lstrip("#")
    return int(value[0:2], 16), int(value[2:4], 16), int(value[4:6], 16)
