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


def recordings(work: Path, only: set[str] | None = None) -> dict[str, Path]:
    """The recordings to photograph: the commands' own, plus copies opened on another tab.

    With ``only``, just the pictures named there (their recordings made alone).
    """
    out: dict[str, Path] = {}

    def want(*pictures: str) -> bool:
        return only is None or bool(only & set(pictures))

    if want("fig2_noise_free", "fig3_snr25"):
        assert sim.main(["--out-dir", str(work)]) == 0
        out |= {"fig2_noise_free": work / "fig2_noise_free.rrd", "fig3_snr25": work / "fig3_snr25.rrd"}
    plant = load_plant()
    if want("fig3_3d"):
        fig3 = simulate(plant, Scenario(noise_snr_db=25.0, seed=1, equations="paper", windows=1, law="exact"))
        table = metrics.markdown_table({"fig3_snr25": metrics.error_figures(fig3)})
        out["fig3_3d"] = recording.write(fig3, work / "fig3_3d.rrd", summary=table, active_tab=1)
    if want("estimator_tab"):
        bias = simulate(plant, Scenario(equations="integral-bias", accel_bias=0.2))
        table = metrics.markdown_table({"bias": metrics.error_figures(bias)})
        out["estimator_tab"] = recording.write(bias, work / "estimator_tab.rrd", summary=table, active_tab=2)
    if want("identification_tab"):
        identify = Scenario(
            duration=4.0,
            noise_snr_db=25.0,
            seed=1,
            equations="integral-bias",
            accel_bias=0.2,
            identify=True,
            prior_damping=2.4,
            prior_stiffness=4.8,
        )
        ident = simulate(plant, identify)
        table = metrics.markdown_table({"identify": metrics.error_figures(ident)})
        out["identification_tab"] = recording.write(ident, work / "identification_tab.rrd", summary=table, active_tab=3)
    if want("mc_integral_bands"):
        mc = ["--runs", "200", "--noise-snr", "25", "--equations", "integral", "--out", str(work / "mc.rrd")]
        assert mc_main(mc) == 0
        out["mc_integral_bands"] = work / "mc.rrd"
    if want("mc_per_run"):
        result, _ = run_monte_carlo(Scenario(noise_snr_db=25.0, equations="integral"), 200)
        out["mc_per_run"] = recording.write_mc(
            result, work / "mc_per_run.rrd", SIGNALS, rms_table({"integral, 25 dB": result}), active_tab=1
        )
    if want("compare"):
        compare = ["--noise-snr", "25", "--seed", "1", "--seeds", "20", "--out", str(work / "compare.rrd")]
        assert compare_main(compare) == 0
        out["compare"] = work / "compare.rrd"
    if want("sweep"):
        sweep = [
            "--grid",
            "noise_snr_db=10,20,30,40",
            "equations=paper,integral,integral-bias",
            "--runs",
            "50",
            "--scheduler",
            "none",
            "--out",
            str(work / "sweep.rrd"),
        ]
        assert sweep_main(sweep) == 0
        out["sweep"] = work / "sweep.rrd"
    chain2 = str(Path(__file__).resolve().parents[1] / "models" / "chain2.xml")
    if want("chain2_snr25"):
        assert sim.main(["--model", chain2, "--noise-snr", "25", "--out", str(work / "chain2_snr25.rrd")]) == 0
        out["chain2_snr25"] = work / "chain2_snr25.rrd"
    if want("chain2_bias"):
        assert (
            sim.main(
                ["--model", chain2, "--noise-snr", "25", "--accel-bias", "0.2", "--out", str(work / "chain2_bias.rrd")]
            )
            == 0
        )
        out["chain2_bias"] = work / "chain2_bias.rrd"
    if want("chain2_mc_bands", "chain2_mc_per_run"):
        assert mc_main(["--model", chain2, "--runs", "100", "--out", str(work / "chain2_mc.rrd")]) == 0
        out["chain2_mc_bands"] = work / "chain2_mc.rrd"
        if want("chain2_mc_per_run"):
            from accfb_mujoco.recording import chain_montecarlo

            result, _ = run_monte_carlo(Scenario.for_chain(noise_snr_db=25.0), 100, chain2)
            out["chain2_mc_per_run"] = chain_montecarlo.write(
                result, work / "chain2_mc_per_run.rrd", "per-run RMS", active_tab=1
            )
    return out


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def screenshot(rrd: Path, png: Path) -> None:
    w, h = SIZE
    command = [
        "xvfb-run",
        "-a",
        "-s",
        f"-screen 0 {w}x{h}x24",
        sys.executable,
        "-m",
        "rerun",
        "--bind",
        "127.0.0.1",
        "--port",
        str(free_port()),
        str(rrd.absolute()),
        "--screenshot-to",
        str(png.absolute()),
        "--window-size",
        f"{w}x{h}",
    ]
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
    p.add_argument("--only", nargs="+", metavar="PICTURE", help="just these pictures (e.g. chain2_mc_bands)")
    args = p.parse_args()
    work, out = Path(args.work_dir), Path(args.out_dir)
    work.mkdir(parents=True, exist_ok=True)
    out.mkdir(parents=True, exist_ok=True)
    for picture, rrd in recordings(work, set(args.only) if args.only else None).items():
        screenshot(rrd, out / f"{picture}.png")
        print(f"wrote {out / picture}.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
