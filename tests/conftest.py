"""Shared fixtures: the reproduced figures are simulated and recorded once per test session."""

from __future__ import annotations

import pytest

from accfb_mujoco import recording
from accfb_mujoco.cli import sim as cli


@pytest.fixture(scope="session")
def figures_dir(tmp_path_factory):
    """Run bare ``accfb-sim`` (Figs. 2 and 3) once into a temporary folder."""
    folder = tmp_path_factory.mktemp("recordings")
    assert cli.main(["--out-dir", str(folder)]) == 0
    return folder


@pytest.fixture(scope="session")
def fig2(figures_dir):
    return recording.load(figures_dir / "fig2_noise_free.rrd")


@pytest.fixture(scope="session")
def fig2_paper_law(figures_dir):
    return recording.load(figures_dir / "fig2_paper_law.rrd")


@pytest.fixture(scope="session")
def fig3(figures_dir):
    return recording.load(figures_dir / "fig3_snr25.rrd")


@pytest.fixture(scope="session")
def record(tmp_path_factory):
    """record(name, *args): run ``accfb-sim --out <tmp>/name.rrd *args`` once per session, load it."""
    folder = tmp_path_factory.mktemp("runs")
    cache = {}

    def run(name: str, *args: str):
        if name not in cache:
            path = folder / f"{name}.rrd"
            assert cli.main(["--out", str(path), *args]) == 0
            cache[name] = recording.load(path)
        return cache[name]

    return run


@pytest.fixture(scope="session")
def compare_recording(tmp_path_factory):
    """``accfb-compare --noise-snr 25 --seeds 2`` (the shared loop) once per session: its .rrd path."""
    from accfb_mujoco.cli.compare import main

    out = tmp_path_factory.mktemp("compare") / "compare.rrd"
    assert main(["--noise-snr", "25", "--seeds", "2", "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="session")
def dask_cluster():
    """A local Dask cluster of two worker processes (one thread each, on 127.0.0.1) for the session.

    Its tests carry ``pytest.mark.xdist_group("dask")``, so one pytest worker runs them all and
    starts this once; it is closed, its processes with it, when the session ends.
    """
    from accfb_mujoco.sweeps.engine import local_cluster

    with local_cluster(2) as cluster:
        yield cluster
