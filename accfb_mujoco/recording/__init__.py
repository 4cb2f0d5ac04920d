"""Rerun recordings of a run: the paper's 12-panel figure, a 3D view, and a reader.

:func:`write` turns a :class:`~accfb_mujoco.loop.Trace` into an ``.rrd`` file, with columns
(``send_columns``), not one ``log`` call per sample. :func:`load` reads every scalar series of
a recording back as numpy arrays, with the configuration stored in it, so that tests (ours and
yours) can check the errors of a recording from the file itself.

Run:  accfb-sim && rerun --bind 127.0.0.1 recordings/*.rrd
"""

from __future__ import annotations

from .compare import write_comparison
from .figure import CONTROL, PANELS, Panel, RecordedTrace, blueprint, panel_range, series_of, trace_of, write
from .montecarlo import mc_blueprint, write_mc
from .reader import Recording, RecordingError, blueprint_layout, load
from .sweep import SweepPanel, SweptField, write_sweep
from .viewer import ViewerError, check_display, open_viewer, viewer_command
from .writer import APP_ID, CONFIG_ENTITY, SUMMARY_ENTITY, TIMELINE, app_id, log_config, log_scalars, save_atomically

__all__ = [
    "APP_ID",
    "CONFIG_ENTITY",
    "CONTROL",
    "PANELS",
    "SUMMARY_ENTITY",
    "TIMELINE",
    "Panel",
    "RecordedTrace",
    "Recording",
    "RecordingError",
    "ViewerError",
    "app_id",
    "blueprint",
    "blueprint_layout",
    "check_display",
    "load",
    "log_config",
    "log_scalars",
    "mc_blueprint",
    "open_viewer",
    "panel_range",
    "save_atomically",
    "series_of",
    "trace_of",
    "viewer_command",
    "write",
    "write_comparison",
    "write_mc",
    "write_sweep",
    "SweptField",
    "SweepPanel",
]
