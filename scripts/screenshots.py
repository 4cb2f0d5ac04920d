"""Regenerate the README's pictures in docs/ from the real Rerun viewer, headless.

Needs Xvfb and Mesa (Debian: xvfb, mesa-vulkan-drivers, libgl1-mesa-dri, libegl1, libvulkan1);
each screenshot takes about 20 s on llvmpipe. Every viewer binds to loopback on a port of its
own, so that it never streams into (or receives from) another viewer on 9876.

Run:  python scripts/screenshots.py [--out-dir docs] [--work-dir /tmp/accfb-shots]
"""

from __future__ import annotations

import argparse
import socket
import subprocess
import sys
from pathlib import Path

from accfb_mujoco import recording
from accfb_mujoco.cli import sim
from accfb_mujoco.cli.compare import main as compare_main
from accfb_mujoco.cli.mc import mc_main
from accfb_mujoco.cli.sweep import sweep_main
from accfb_mujoco.numerics import metrics
from accfb_mujoco.numerics.statistics import SIGNALS, rms_table
from accfb_mujoco.simulation.loop import Scenario, simulate
from accfb_mujoco.simulation.montecarlo import run_monte_carlo
from accfb_mujoco.simulation.plant import load_plant

SIZE = (1600, 1000)


def recordings(work: Path) -> dict[str, Path]:
    """The recordings to photograph: the commands' own, plus copies opened on another tab."""
    assert sim.main(["--out-dir", str(work)]) == 0
    plant = load_plant()
    fig3 = simulate(plant, Scenario(noise_snr_db=25.0, seed=1, equations="paper", windows=1, law="exact"))
    table = metrics.markdown_table({"fig3_snr25": metrics.error_figures(fig3)})
    recording.write(fig3, work / "fig3_3d.rrd", summary=table, active_tab=1)
    bias = simulate(plant, Scenario(equations="integral-bias", accel_bias=0.2))
    table = metrics.markdown_table({"bias": metrics.error_figures(bias)})
    recording.write(bias, work / "estimator_tab.rrd", summary=table, active_tab=2)
    identify = Scenario(duration=4.0, noise_snr_db=25.0, seed=1, equations="integral-bias", accel_bias=0.2,
                        identify=True, prior_damping=2.4, prior_stiffness=4.8)  # fmt: skip
    ident = simulate(plant, identify)
    table = metrics.markdown_table({"identify": metrics.error_figures(ident)})
    recording.write(ident, work / "identification_tab.rrd", summary=table, active_tab=3)
    mc = ["--runs", "200", "--noise-snr", "25", "--equations", "integral", "--out", str(work / "mc.rrd")]
    assert mc_main(mc) == 0
    result, _ = run_monte_carlo(Scenario(noise_snr_db=25.0, equations="integral"), 200)
    recording.write_mc(result, work / "mc_per_run.rrd", SIGNALS, rms_table({"integral, 25 dB": result}), active_tab=1)
    assert compare_main(["--noise-snr", "25", "--seed", "1", "--seeds", "20", "--out", str(work / "compare.rrd")]) == 0
    sweep = ["--grid", "noise_snr_db=10,20,30,40", "equations=paper,integral,integral-bias", "--runs", "50",
             "--scheduler", "none", "--out", str(work / "sweep.rrd")]  # fmt: skip
    assert sweep_main(sweep) == 0
    names = {"fig2_noise_free": "fig2_noise_free", "fig3_snr25": "fig3_snr25", "fig3_3d": "fig3_3d",
             "estimator_tab": "estimator_tab", "mc": "mc_integral_bands", "mc_per_run": "mc_per_run",
             "identification_tab": "identification_tab", "compare": "compare", "sweep": "sweep"}  # fmt: skip
    return {picture: work / f"{name}.rrd" for name, picture in names.items()}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def screenshot(rrd: Path, png: Path) -> None:
    w, h = SIZE
    command = ["xvfb-run", "-a", "-s", f"-screen 0 {w}x{h}x24", sys.executable, "-m", "rerun",
               "--bind", "127.0.0.1", "--port", str(free_port()), str(rrd.absolute()),
               "--screenshot-to", str(png.absolute()), "--window-size", f"{w}x{h}"]  # fmt: skip
    subprocess.run(command, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:  # the viewer renders at twice the logical size: keep the pictures small
        from PIL import Image
    except ImportError:
        return
    Image.open(png).convert("RGB").resize(SIZE, Image.LANCZOS).save(png, optimize=True)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out-dir", default="docs", help="where the pictures go")
    p.add_argument("--work-dir", default="/tmp/accfb-shots", help="where the recordings go")
    args = p.parse_args()
    work, out = Path(args.work_dir), Path(args.out_dir)
    work.mkdir(parents=True, exist_ok=True)
    out.mkdir(parents=True, exist_ok=True)
    for picture, rrd in recordings(work).items():
        screenshot(rrd, out / f"{picture}.png")
        print(f"wrote {out / picture}.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
