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
    "excited": (44, 160, 44),
    "plus_2sigma": (127, 127, 127),
    "minus_2sigma": (127, 127, 127),
}
# The colours as the panel titles name them: the titles carry the key, so that no legend box
# covers the curves.
COLOR_NAMES = {
    "reference": "grey",
    "true": "blue",
    "estimate": "red",
    "measured": "orange",
    "dropped": "yellow crosses",
    "bias_estimate": "red",
    "bias_true": "blue",
    "error": "green",
    "plus_2sigma": "grey",
}
# How a title names a role where its entity name would not read: the band's two lines are one entry,
# the predicted ±2σ (short: the titles must show whole at the docs' size)
ROLE_NAMES = {"plus_2sigma": "±2σ"}
# Line widths in points. Rerun draws a panel's series in name order (estimate, measured,
# reference, true), so a series drawn early is wide and the ones drawn over it thin: the
# estimate is a wide band under a thin true line (where they agree, the truth shows inside a red
# halo), and the noisy measured acceleration is an orange band around the thin true one.
WIDTHS = {
    "estimate": 5.0,
    "measured": 3.5,
    "reference": 2.0,
    "true": 1.2,
    "bias_estimate": 5.0,
    "plus_2sigma": 1.0,
    "minus_2sigma": 1.0,
}


def key(roles) -> str:
    """The colour key of a panel's series, for its title: "reference grey, true blue, estimate red"."""
    return ", ".join(
        f"{ROLE_NAMES.get(role, role.removeprefix('bias_'))} {COLOR_NAMES[role]}"
        for role in roles
        if role in COLOR_NAMES
    )


# Tableau's ten colours and the light green of the comparison, by name, for the titles and keys
PALETTE = {
    (214, 39, 40): "red",
    (31, 119, 180): "blue",
    (44, 160, 44): "green",
    (148, 103, 189): "purple",
    (255, 127, 14): "orange",
    (140, 86, 75): "brown",
    (227, 119, 194): "pink",
    (127, 127, 127): "grey",
    (188, 189, 34): "olive",
    (23, 190, 207): "cyan",
    (152, 223, 138): "light green",
}


def color_name(color) -> str:
    """The name of an RGB colour of :data:`PALETTE`; ``ValueError`` for another, which a key could not name."""
    rgb = tuple(int(c) for c in color)[:3]
    if rgb not in PALETTE:
        raise ValueError(f"the colour {rgb} has no name in recording.styles.PALETTE: add it there")
    return PALETTE[rgb]


# several accelerometers' noise sigma-hat (a rig's controller), one line each under NOISE_STD_ENTITY/<sensor>,
# coloured in the model's sensor order
NOISE_STD_ENTITY = "estimator/noise_std"
SENSOR_COLORS = ((31, 119, 180), (255, 127, 14), (44, 160, 44), (148, 103, 189), (140, 86, 75), (23, 190, 207))


def sensor_color(r: int) -> tuple[int, int, int]:
    """The colour of accelerometer r's sigma-hat line."""
    return SENSOR_COLORS[r % len(SENSOR_COLORS)]


def line_color(path: str, role: str, default, sensors=()) -> tuple:
    """A series' colour by its role, the writers' rule; a sensor's sigma-hat by the sensor's place in
    ``sensors`` (the model's accelerometers)."""
    if path.startswith(NOISE_STD_ENTITY + "/") and role in sensors:
        return sensor_color(list(sensors).index(role))
    return COLORS.get(role, default)
