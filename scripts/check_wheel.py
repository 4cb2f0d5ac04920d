"""A newcomer's install: build the wheel, install it in a fresh virtual environment, and run every
command of README.md and docs/*.md, and every Python example of those pages, from an empty folder
outside the checkout.

Run:  python scripts/check_wheel.py                 # runs capped at 2000 per command (about 5 minutes)
      python scripts/check_wheel.py --full          # every command exactly as written (1e6 runs: hours)
      python scripts/check_wheel.py --keep /tmp/x   # keep the venv and the folder, to look inside

It needs the network: pip fetches hatchling to build the wheel, and the dependencies (MuJoCo, Rerun,
Dask, pyarrow, numpy) to install it, from its cache when it has them. It is not part of the test
suite (tests/test_models.py checks the wheel's file list and the name resolution, fast). Measured
on a shared 2-core machine with pip's cache warm: the build and the install 17 s, the 26 commands
about 4 minutes with the default cap (the sweeps and accfb-compare are the longest, 14–44 s each).

What a user would bring is made here first, as the docs say: the example log (docs/example/, which
the wheel does not hold) is copied into the folder, and ``my_slider.xml`` (a model of your own,
docs/sweeps.md) is written from the shipped slider by the command that page shows. A command that
uses a running Dask cluster (``--scheduler tcp://...``) gets one, started as docs/sweeps.md shows
(``dask scheduler``, ``dask worker``) on a free port, and stopped after it; a real-time run streamed
to a running viewer (``--connect``) gets a headless Rerun gRPC server on a free loopback port.
"""

from __future__ import annotations

import argparse
import os
import re
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
from commands import PAGES, documented_commands  # noqa: E402  (the same reading of the docs as the tests)

CAP = 2000  # runs per command unless --full
MY_SLIDER = re.compile(r"^\s+(sed .*> my_slider\.xml)$", re.M)


def capped(command: str, cap: int | None) -> str:
    """``command`` with ``--runs N`` lowered to ``cap`` (None: as written)."""
    if cap is None:
        return command
    return re.sub(r"--runs (\d+)", lambda m: f"--runs {min(int(m.group(1)), cap)}", command)


def run(argv, cwd: Path, env: dict, shell: bool = False) -> tuple[int, float, str]:
    start = time.perf_counter()
    done = subprocess.run(argv, cwd=cwd, env=env, shell=shell, capture_output=True, text=True)
    return done.returncode, time.perf_counter() - start, (done.stdout + done.stderr).strip()


def step(what: str, argv, cwd: Path, env: dict, shell: bool = False) -> str:
    code, seconds, output = run(argv, cwd, env, shell)
    print(f"{'ok' if code == 0 else 'FAILED'} ({seconds:.0f} s): {what}", flush=True)
    if code != 0:
        sys.exit(f"{what}: exit status {code}\n{output}")
    return output


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def with_cluster(command: str, cwd: Path, env: dict) -> tuple[str, tuple[int, float, str]]:
    """Run a ``--scheduler tcp://...`` command against a cluster of two workers started for it."""
    port = str(free_port())
    address = f"tcp://127.0.0.1:{port}"
    line = re.sub(r"tcp://\S+", address, command)
    quiet = dict(cwd=cwd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    cluster = [
        subprocess.Popen(["dask", "scheduler", "--host", "127.0.0.1", "--port", port, "--no-dashboard"], **quiet),
        subprocess.Popen(["dask", "worker", address, "--nworkers", "2", "--nthreads", "1", "--no-dashboard"], **quiet),
    ]
    try:
        return line, run(shlex.split(line), cwd, env)  # the command waits for the workers to join
    finally:
        for proc in reversed(cluster):  # each in its own process group: the worker's nannies go with it
            os.killpg(proc.pid, signal.SIGTERM)
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()


def with_viewer(command: str, python: str, cwd: Path, env: dict) -> tuple[str, tuple[int, float, str]]:
    """Run a ``--connect HOST:PORT`` command (a real-time run streamed to a running viewer) against a
    headless Rerun gRPC server started for it on a free loopback port, as docs/live.md's viewer would be."""
    port = str(free_port())
    line = re.sub(r"--connect \S+", f"--connect 127.0.0.1:{port}", command)
    # the binary itself, not the rerun_cli Python wrapper: killing the wrapper would leave the server running
    where = "import pathlib, rerun_cli; print(pathlib.Path(rerun_cli.__file__).parent / 'rerun')"
    binary = subprocess.run([python, "-c", where], env=env, capture_output=True, text=True, check=True).stdout.strip()
    server = subprocess.Popen(
        [binary, "--serve-grpc", "--bind", "127.0.0.1", "--port", port],
        cwd=cwd,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        for _ in range(100):  # listening within 10 s
            try:
                socket.create_connection(("127.0.0.1", int(port)), timeout=1.0).close()
                break
            except OSError:
                time.sleep(0.1)
        return line, run(shlex.split(line), cwd, env)
    finally:
        server.kill()
        server.wait()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--full", action="store_true", help="run every command as written (no cap on --runs)")
    parser.add_argument("--cap", type=int, default=CAP, help="the most runs a command makes (default: %(default)s)")
    parser.add_argument("--keep", metavar="DIR", help="work in DIR (kept) instead of a temporary folder")
    args = parser.parse_args()
    base = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="accfb-wheel-"))
    base.mkdir(parents=True, exist_ok=True)
    dist, venv, work = base / "dist", base / "venv", base / "x"
    for folder in (dist, work):
        shutil.rmtree(folder, ignore_errors=True)
        folder.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV", "PYTHONHOME")}
    env["PIP_DISABLE_PIP_VERSION_CHECK"] = "1"
    started = time.perf_counter()

    step(
        "build the wheel",
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(dist), str(ROOT)],
        ROOT,
        env,
    )
    wheel = next(dist.glob("accfb_mujoco-*.whl"))
    shutil.rmtree(venv, ignore_errors=True)
    step("a fresh virtual environment", ["python3", "-m", "venv", str(venv)], base, env)
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    env["VIRTUAL_ENV"] = str(venv)
    python = str(venv / "bin" / "python")
    step(f"pip install {wheel.name}", [python, "-m", "pip", "install", "-q", str(wheel)], work, env)
    where = step(
        "import from the wheel", [python, "-c", "import accfb_mujoco; print(accfb_mujoco.__file__)"], work, env
    )
    if not where.startswith(str(venv)):
        sys.exit(f"accfb_mujoco was imported from {where}, not from the fresh environment")
    print(f"installed in {time.perf_counter() - started:.0f} s; running the docs' commands in {work}", flush=True)

    # what a user brings: the example log, and a model of their own made as docs/sweeps.md shows
    shutil.copytree(ROOT / "docs" / "example", work / "docs" / "example")
    make_model = MY_SLIDER.search((ROOT / "docs" / "sweeps.md").read_text(encoding="utf-8")).group(1)
    step(make_model, make_model, work, env, shell=True)

    commands = list(dict.fromkeys(c for _, c in documented_commands()))
    cap = None if args.full else args.cap
    failed, times = [], []
    for command in commands:
        line = capped(command, cap)
        if "--scheduler tcp://" in line:
            line, (code, seconds, output) = with_cluster(line, work, env)
        elif "--realtime" in line and "--connect " in line:
            line, (code, seconds, output) = with_viewer(line, python, work, env)
        else:
            code, seconds, output = run(shlex.split(line), work, env)
        if code == 2 and "--spawn" in line and "no display" in output and not env.get("DISPLAY"):
            code = 0  # a viewer to open needs a display: without one, the one-line refusal is the answer
            output = f"(no display here: refused in one line, as documented) {output}"
        times.append(seconds)
        shown = line if line == command else f"{line}   (as written: {command})"
        print(f"{'ok' if code == 0 else 'FAILED'} ({seconds:.0f} s): {shown}", flush=True)
        if code != 0:
            failed.append(command)
            print("    " + output.replace("\n", "\n    ")[-2000:])

    code, seconds, output = run(["accfb-sim", "--model", "chain9"], work, env)
    if code != 2 or len(output.splitlines()) != 1 or "chain2, chain3, slider" not in output:
        failed.append("accfb-sim --model chain9 (one line, exit 2)")
    print(f"{'ok' if code == 2 else 'FAILED'}: an unknown model name: {output}")

    for page in PAGES:  # every Python example, after the commands that wrote the recordings it reads
        for k, example in enumerate(re.findall(r"```python\n(.*?)```", page.read_text(encoding="utf-8"), re.S)):
            what = f"the Python example {k + 1} of {page.relative_to(ROOT)}"
            code, seconds, output = run([python, "-c", example], work, env)
            print(f"{'ok' if code == 0 else 'FAILED'} ({seconds:.0f} s): {what}\n    " + output.replace("\n", "\n    "))
            if code != 0:
                failed.append(what)

    total = time.perf_counter() - started
    print(f"\n{len(times)} commands in {sum(times):.0f} s, {total:.0f} s in all")
    if failed:
        print("failed:\n  " + "\n  ".join(failed))
    if not args.keep:
        shutil.rmtree(base, ignore_errors=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
