"""Shared fixtures: the reproduced figures and the other costly recordings are made once per test session.

Under pytest-xdist every worker is a session of its own, so a plain session fixture would make each
recording once per worker. :func:`once` makes it once for the whole run: the first worker to need it
writes it into a folder all workers share, under a file lock; the others wait for it and read it.
"""

from __future__ import annotations

import contextlib
import fcntl
import io
import json
import os
from collections.abc import Callable
from pathlib import Path

import pytest

# One BLAS thread per pytest worker, as Dask gives each of its worker processes (its nanny's
# pre-spawn-environ). OpenBLAS otherwise starts a thread per core in each of the two workers, and
# their small LAPACK calls (SciPy's expm in the tests' exact truths) contend for the two cores:
# test_general_irregular's first test measured 0.4 s alone and 11 s beside the other worker. Set
# here, in the process that starts the workers, before any of them imports numpy; a value the
# caller exported is kept.
for _threads in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_threads, "1")

from accfb_mujoco import recording  # noqa: E402
from accfb_mujoco.cli import sim as cli  # noqa: E402


@pytest.fixture(scope="session")
def shared_dir(tmp_path_factory) -> Path:
    """A folder of this test run that every xdist worker sees (each worker's own base folder otherwise)."""
    base = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):  # base is <run>/popen-gwN: the run's folder is its parent
        base = base.parent
    folder = base / "shared"
    folder.mkdir(exist_ok=True)
    return folder


def once(folder: Path, name: str, make: Callable[[Path], None]) -> Path:
    """``folder / name``, made by ``make(path)`` in the first worker that asks; the others wait for it.

    A ``make`` that fails leaves no mark: the next worker to ask tries again, and fails as loudly.
    """
    path, done = folder / name, folder / f"{name}.done"
    with open(folder / f"{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
        if not done.exists():
            make(path)
            done.touch()
    return path


@pytest.fixture(scope="session")
def figures_dir(shared_dir):
    """Run bare ``accfb-sim`` (Figs. 2 and 3) once into a temporary folder."""

    def make(folder: Path) -> None:
        assert cli.main(["--out-dir", str(folder)]) == 0

    return once(shared_dir, "recordings", make)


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
def record(shared_dir):
    """record(name, *args): run ``accfb-sim --out <tmp>/name.rrd *args`` once per test run, load it."""
    cache = {}

    def run(name: str, *args: str):
        def make(path: Path) -> None:
            assert cli.main(["--out", str(path), *args]) == 0

        if name not in cache:
            cache[name] = recording.load(once(shared_dir, f"{name}.rrd", make))
        return cache[name]

    return run


@pytest.fixture(scope="session")
def command_once(shared_dir):
    """command_once(name, main, argv): ``main(argv)`` run in-process once per test run, for tests that read the
    same run: (exit status, stdout, stderr lines, its folder). ``{dir}`` in argv is that folder (for --out)."""

    def run(name: str, main, argv: list[str]):
        def make(folder: Path) -> None:
            folder.mkdir(exist_ok=True)  # a failed make may have left it
            out, err = io.StringIO(), io.StringIO()
            with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
                try:
                    code = main([arg.replace("{dir}", str(folder)) for arg in argv])
                except SystemExit as exc:  # argparse's own errors
                    code = exc.code
            printed = {"code": code, "out": out.getvalue(), "err": err.getvalue()}
            (folder / "printed.json").write_text(json.dumps(printed))

        folder = once(shared_dir, name, make)
        printed = json.loads((folder / "printed.json").read_text())
        return printed["code"], printed["out"], printed["err"].strip().splitlines(), folder

    return run


# accfb-sweep with eps auto over M = 0.9 and 1.01 mm, 6 runs at 25 dB with 20 % of the samples dropped: at
# 0.9 mm no run has an estimate in the RMS window, at 1.01 mm three have none (test_sweep_auto, test_eps_auto_rms)
EPS_AUTO_SWEEP = ["--runs", "6", "--eps", "auto", "--drop-rate", "0.2", "--snr", "25", "--duration", "2"]
EPS_AUTO_SWEEP += ["--scheduler", "none", "--max-std", "0.001", "--grid", "max_std=0.0009,0.00101"]


@pytest.fixture(scope="session")
def eps_auto_sweep(command_once):
    """EPS_AUTO_SWEEP run once per test run, into r.parquet and s.rrd: (exit status, stdout, stderr lines, folder)."""
    from accfb_mujoco.cli.sweep import sweep_main

    argv = [*EPS_AUTO_SWEEP, "--results", "{dir}/r.parquet", "--out", "{dir}/s.rrd"]
    return command_once("eps_auto_sweep", sweep_main, argv)


@pytest.fixture(scope="session")
def compare_recording(shared_dir):
    """``accfb-compare --noise-snr 25 --seeds 2`` (the shared loop) once per test run: its .rrd path."""
    from accfb_mujoco.cli.compare import main

    def make(out: Path) -> None:
        assert main(["--noise-snr", "25", "--seeds", "2", "--out", str(out)]) == 0

    return once(shared_dir, "compare.rrd", make)


@pytest.fixture(scope="session")
def dask_cluster():
    """A local Dask cluster of two worker processes (one thread each, on 127.0.0.1) for the session.

    Its tests carry ``pytest.mark.xdist_group("dask")``, so one pytest worker runs them all and
    starts this once; it is closed, its processes with it, when the session ends.
    """
    from accfb_mujoco.sweeps.engine import local_cluster

    with local_cluster(2) as cluster:
        yield cluster
