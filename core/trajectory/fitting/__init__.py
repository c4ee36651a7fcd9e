"""Alignments fitted to surveyed points: `fit_alignment` (in `fit`, which says how) finds the lines,
clothoids and arcs through points given in order along a path. Rooms: `survey` (nodes, noise level,
spikes), `segmentation` (heading vs station into elements), `refinement` (joint least squares,
exact closure), `search` (changes of the element sequence), `fit` (the four steps in order).
"""

from .fit import MIN_POINTS, fit_alignment

__all__ = ["MIN_POINTS", "fit_alignment"]
