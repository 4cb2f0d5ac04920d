"""Colours and line widths, one per role, the same in every view."""

from __future__ import annotations

# One colour per role, the same in every panel.
COLORS = {
    "reference": (120, 120, 120),
    "true": (31, 119, 180),
    "estimate": (214, 39, 40),
    "measured": (255, 127, 14),
    "error": (44, 160, 44),
    "u": (148, 103, 189),
    "dropped": (255, 215, 0),
    "window_start": (200, 200, 200),
    "bias_estimate": (214, 39, 40),
    "bias_true": (31, 119, 180),
}
# Line widths in points. Rerun draws a panel's series in name order (estimate, measured,
# reference, true), so the estimate is a wide band under a thin true line: where the two agree,
# the truth shows inside a red halo.
WIDTHS = {"estimate": 5.0, "measured": 1.5, "reference": 2.0, "true": 1.5, "bias_estimate": 5.0}
