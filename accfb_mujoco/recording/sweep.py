"""Sweep recordings: each figure against each swept field, one tab per field, and the table.

Rerun's plots draw against the active timeline, and a recording has one at a time, so every tab
shares the sequence timeline ``swept value``: in the tab of a field, its values sit there scaled
to whole numbers (eps of 0.02 and 0.05 s at 20 and 50, "eps in ms"; a field of names at 0, 1, 2,
... in the order typed), as each tab's text view ("Axis and colours") says. The other swept fields give the series: one
colour per combination of their values, named in that view (no legends, as in the other
recordings). Each RMS is drawn as log10 (Rerun's plots have no log axis): the median a line
(points for a field of names), p5 down-triangles and p95 up-triangles in the same colour; the
share of runs that diverged is drawn as it is. The values themselves are stored under
``sweep/...`` for :func:`~accfb_mujoco.recording.load`, what is drawn under ``sweep_log10/...``
and ``sweep_linear/...``.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from .axes import data_range
from .styles import PALETTE as STYLE_PALETTE
from .writer import SUMMARY_ENTITY, app_id, log_config, log_scalars, save_atomically

TIMELINE = "swept value"
KEY_ENTITY = "sweep_key"  # sweep_key/<field>: the axis and colours of the field's tab
PALETTE = list(STYLE_PALETTE)[:10]  # Tableau's ten colours
PALETTE_NAMES = [STYLE_PALETTE[c] for c in PALETTE]
SI_PREFIXES = {0: "", 3: "m", 6: "µ", 9: "n"}
LIMIT = 2**62  # a position must fit the timeline's int64


@dataclass(frozen=True)
class SweptField:
    """A swept field as the recording draws it: its name, unit, each value's label, numbers (None: names)."""

    name: str
    unit: str
    labels: tuple[str, ...]
    numbers: tuple[float | None, ...] | None


@dataclass(frozen=True)
class SweepPanel:
    """A figure's panel: its ``key`` (entity name), the ``figure`` in the results, title, drawn as log10 or not."""

    key: str
    figure: str
    title: str
    log: bool


def positions(field: SweptField) -> tuple[list[int | None], str]:
    """Each value's place on the timeline, and what the x-axis reads (``in ms``, ``0 paper, 1 integral``).

    Numbers are scaled by the least power of ten (up to 1e9) that makes them whole; seconds take
    an SI prefix. Names are numbered in the order given.
    """
    if field.numbers is None:
        return list(range(len(field.labels))), ", ".join(f"{i} {lab}" for i, lab in enumerate(field.labels))
    finite = [v for v in field.numbers if v is not None]
    power = 0
    for power in range(10):
        scaled = [v * 10**power for v in finite]
        if all(abs(s - round(s)) <= 1e-6 * max(1.0, abs(s)) for s in scaled):
            break
    if field.unit == "s" and power > 0:
        power = min(p for p in SI_PREFIXES if p >= power)
    while power > 0 and any(abs(v) * 10**power >= LIMIT for v in finite):
        power -= 1
    places = [
        None if v is None else int(round(v * 10**power)) if abs(v) * 10**power < LIMIT else None for v in field.numbers
    ]
    if field.unit == "s":
        step = f"{SI_PREFIXES.get(power, f'1e-{power} ')}s"
    elif power == 0:
        step = field.unit
    else:
        step = f"{10.0**-power:g}" + (f" {field.unit}" if field.unit else "")
    caption = f"in {step}" if step else "as it is"
    if any(p is None for p in places):
        caption += "; none not drawn"
    return places, caption


def _view_range(places: list[int]) -> rrb.TimeAxis | None:
    if not places:
        return None
    lo, hi = min(places), max(places)
    margin = max(1, math.ceil(0.05 * (hi - lo)))
    return rrb.TimeAxis(
        view_range=rrb.TimeRange(
            start=rrb.TimeRangeBoundary.absolute(seq=lo - margin), end=rrb.TimeRangeBoundary.absolute(seq=hi + margin)
        )
    )


def write_sweep(
    fields: list[SweptField],
    settings: list[tuple[tuple[int, ...], dict]],
    panels: list[SweepPanel],
    path: str | os.PathLike,
    summary: str,
    config: dict,
    active_tab: int = 0,
) -> Path:
    """Record each panel's figure against each swept field.

    Parameters
    ----------
    fields : list of SweptField
        The swept fields, in the grid's order.
    settings : list of (indices, figures)
        Each finished setting: the index of its value on each field, and ``figures[figure]`` its
        (median, p5, p95, mean).
    panels : list of SweepPanel
        What to draw, one panel per figure.
    path, summary, config
        The .rrd file, the Markdown table (tab "Table") and the stored configuration.
    active_tab : int
        The tab shown first (a field's, in the grid's order; the table's is the last).
    """
    tabs, drawn = [], []
    for f_index, field in enumerate(fields):
        places, caption = positions(field)
        others = [i for i in range(len(fields)) if i != f_index]
        combos = sorted({tuple(ix[i] for i in others) for ix, _ in settings})
        names = [
            " ".join(f"{fields[i].name}={fields[i].labels[c]}" for i, c in zip(others, combo, strict=True))
            for combo in combos
        ]
        # the tab's title: the field, its axis, and the colour of each combination of the others' values
        values = ["/".join(fields[i].labels[c] for i, c in zip(others, combo, strict=True)) for combo in combos]
        key = ", ".join(f"{PALETTE_NAMES[j % 10]} {v}" for j, v in enumerate(values))
        # the tab's title is the field alone (several tabs share one row); its axis and colours
        # are told in a text view of the tab
        title = field.name
        text = f"**x axis:** {field.name}, {caption}."
        if others:
            text += f"\n\n**colours** ({'/'.join(fields[i].name for i in others)}): {key}."
        else:  # one swept field: one series, no key to give
            text += f"\n\n**colour:** {PALETTE_NAMES[0]}, the only series (one field is swept)."
        shown = [p for p in places if p is not None]
        axis_x = _view_range(shown)
        legend = rrb.PlotLegend(visible=len(combos) > len(PALETTE))  # colours repeat: then the legend tells
        marks = "median line" if field.numbers is not None else "median dots"
        views = []
        for panel in panels:
            root = f"{_shown(panel)}/{field.name}/{panel.key}"
            name = f"{panel.title}; {marks}, p5 ▼, p95 ▲" if panel.log else panel.title
            if panel.log:  # every setting's log10 median, p5 and p95, readably (the marks inside the frame)
                with np.errstate(divide="ignore", invalid="ignore"):
                    logs = np.log10(np.array([figs[panel.figure][:3] for _, figs in settings], dtype=float))
                axis_y = rrb.ScalarAxis(range=data_range(logs[np.isfinite(logs)], 0.5, rows=4))
            else:
                axis_y = rrb.ScalarAxis(range=(-0.05, 1.05))  # a share of runs
            views.append(rrb.TimeSeriesView(origin=root, name=name, axis_x=axis_x, axis_y=axis_y, plot_legend=legend))
        marks_text = "median line" if field.numbers is not None else "median dots"
        text += f"\n\n**marks:** {marks_text}, p5 ▼, p95 ▲ (log10 of each RMS); the share that diverged as it is."
        views.append(rrb.TextDocumentView(origin=f"{KEY_ENTITY}/{field.name}", name="Axis and colours"))
        tabs.append(rrb.Grid(*views, grid_columns=2, name=title))
        drawn.append((field, places, others, combos, names, text))
    blueprint_ = rrb.Blueprint(
        rrb.Tabs(*tabs, rrb.TextDocumentView(origin=SUMMARY_ENTITY, name="Table"), active_tab=active_tab),
        rrb.TimePanel(timeline=TIMELINE, play_state="following", state="collapsed"),
        collapse_panels=True,
    )

    def log(rec: rr.RecordingStream) -> None:
        log_config(rec, config, summary)
        for field, places, others, combos, names, text in drawn:
            rec.log(f"{KEY_ENTITY}/{field.name}", rr.TextDocument(text, media_type="text/markdown"), static=True)
            for j, combo in enumerate(combos):
                mine = [(ix, figs) for ix, figs in settings if tuple(ix[i] for i in others) == combo]
                mine = [(places[ix[fields.index(field)]], figs) for ix, figs in mine]
                mine = sorted((p, figs) for p, figs in mine if p is not None)
                x = np.array([p for p, _ in mine], dtype=np.int64)
                color = PALETTE[j % len(PALETTE)]
                label = names[j] or field.name
                for panel in panels:
                    _log_panel(
                        rec,
                        panel,
                        field,
                        j,
                        x,
                        [figs[panel.figure] for _, figs in mine],
                        color,
                        label,
                        field.numbers is not None,
                    )

    return save_atomically(path, blueprint_, log, app_id("sweep", path))


def _shown(panel: SweepPanel) -> str:
    return "sweep_log10" if panel.log else "sweep_linear"


def _log_panel(rec, panel: SweepPanel, field: SweptField, j: int, x, stats, color, label: str, lines: bool) -> None:
    stats = np.array(stats, dtype=float).reshape(-1, 4)  # median, p5, p95, mean
    raw = f"sweep/{field.name}/{panel.key}/s{j}"
    for column, stat in enumerate(("median", "p5", "p95", "mean")):
        log_scalars(rec, f"{raw}/{stat}", x, stats[:, column], timeline=TIMELINE)
    shown = f"{_shown(panel)}/{field.name}/{panel.key}/s{j}"
    if not panel.log:  # the share of runs that diverged: the mean of a 0/1 figure, drawn as it is
        style = (
            rr.SeriesLines(names=f"{label} mean", colors=color, widths=2.5)
            if lines
            else rr.SeriesPoints(names=f"{label} mean", colors=color, markers="circle", marker_sizes=4.0)
        )
        rec.log(f"{shown}/mean", style, static=True)
        log_scalars(rec, f"{shown}/mean", x, stats[:, 3], timeline=TIMELINE)
        return
    styles = {
        "median": rr.SeriesLines(names=f"{label} median", colors=color, widths=2.5)
        if lines
        else rr.SeriesPoints(names=f"{label} median", colors=color, markers="circle", marker_sizes=4.0),
        "p5": rr.SeriesPoints(names=f"{label} p5", colors=color, markers="down", marker_sizes=5.0),
        "p95": rr.SeriesPoints(names=f"{label} p95", colors=color, markers="up", marker_sizes=5.0),
    }
    for column, stat in enumerate(("median", "p5", "p95")):
        rec.log(f"{shown}/{stat}", styles[stat], static=True)
        with np.errstate(divide="ignore", invalid="ignore"):
            logs = np.log10(stats[:, column])
        ok = np.isfinite(logs)
        log_scalars(rec, f"{shown}/{stat}", x[ok], logs[ok], timeline=TIMELINE)
