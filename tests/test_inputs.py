"""Every command's inputs: one clear line (exit 2) for every bad value, model check, divergence, MuJoCo's warnings.

The commands' ``main`` functions run in-process (capsys): no subprocess per case.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import mujoco
import numpy as np
import pytest
from commands import call

from accfb_mujoco.cli import compare as compare_cli
from accfb_mujoco.cli import mc as mc_cli
from accfb_mujoco.cli import sim as sim_cli
from accfb_mujoco.cli import sweep as sweep_cli
from accfb_mujoco.cli.common import EXIT_DIVERGED
from accfb_mujoco.numerics.metrics import RMS_WINDOW
from accfb_mujoco.numerics.noise import SEED_MAX, SNR_LIMIT_DB
from accfb_mujoco.simulation import messages
from accfb_mujoco.simulation.loop import run_batch
from accfb_mujoco.simulation.plant import (
    CONDITION_RATIO_WARN,
    MAX_VALUE,
    TIMESTEP_RESOLUTION,
    ModelError,
    conditioning,
    default_model_path,
    load_plant,
)
from accfb_mujoco.simulation.scenario import MAX_PHYSICS_STEPS, MAX_WINDOWS, Scenario

MAINS = {"sim": sim_cli.main, "mc": mc_cli.mc_main, "sweep": sweep_cli.sweep_main, "compare": compare_cli.main}
GOOD = default_model_path().read_text()
PARAMS = load_plant().params


def model(tmp_path: Path, old: str, new: str, name: str = "m.xml") -> str:
    assert old in GOOD
    path = tmp_path / name
    path.write_text(GOOD.replace(old, new, 1))
    return str(path)


def one_line(code, err, *words):
    assert code == 2, err
    assert len(err) == 1 and "Traceback" not in err[0], err
    for w in words:
        assert w in err[0], err
    return err[0]


# ---------------------------------------------------------------------------------------------
# numeric options: huge, tiny, non-finite, out of range, in every command

HUGE = "1e308"
BAD_OPTIONS = [
    # (command, argv, words the line must contain)
    ("sim", ["--noise-snr", HUGE], ["--noise-snr", f"{SNR_LIMIT_DB:.0f}"]),
    ("sim", ["--noise-snr", "-1e308"], ["--noise-snr"]),
    ("sim", ["--duration", HUGE], ["--duration", f"{MAX_PHYSICS_STEPS:g}"]),
    ("sim", ["--duration", "1e7"], ["--duration", "physics steps"]),
    ("sim", ["--control-period", HUGE], ["--control-period"]),
    ("sim", ["--control-period", "1e-300"], ["--control-period", "multiple"]),
    ("sim", ["--control-period", "0.1"], ["--eps", "control period"]),
    ("sim", ["--x0", HUGE], ["--x0", f"{MAX_VALUE:g}"]),
    ("sim", ["--x0", "5e9"], ["--x0", "reset"]),  # finite, but k x0 past MuJoCo's bound
    ("sim", ["--v0", "-1e300"], ["--v0"]),
    ("sim", ["--accel-bias", HUGE], ["--accel-bias"]),
    ("sim", ["--eps", "1e-300"], ["--eps", "control period"]),
    ("sim", ["--eps", HUGE], ["eps = 1e+308"]),
    ("sim", ["--t-max", "-1"], ["--t-max"]),
    ("sim", ["--t-max", "0.01"], ["--t-max"]),
    ("sim", ["--windows", "100000000000"], ["--windows", str(MAX_WINDOWS)]),
    ("sim", ["--windows", "1000", "--t-max", "0.5", "--eps", "0.0003"], ["--eps"]),
    ("sim", ["--windows", "2.5"], ["--windows", "whole"]),
    ("sim", ["--seed", str(2**64), "--noise-snr", "20"], ["--seed", str(SEED_MAX)]),
    ("sim", ["--seed", "1e3"], ["--seed", "whole"]),
    ("sim", ["--seed", "9" * 5000], ["--seed", "5000 characters"]),
    ("sim", ["--drop-rate", HUGE], ["--drop-rate"]),
    ("mc", ["--seed", str(SEED_MAX), "--runs", "2"], ["--seed", str(SEED_MAX - 1)]),
    ("mc", ["--seed", str(2**64)], ["--seed"]),
    ("mc", ["--runs", "10000000000"], ["--runs"]),
    ("mc", ["--noise-snr", HUGE], ["--noise-snr"]),
    ("mc", ["--duration", HUGE], ["--duration"]),
    ("mc", ["--windows", "100000000000"], ["--windows"]),
    ("mc", ["--accel-bias", "-1e308"], ["--accel-bias"]),
    ("mc", ["--runs", "200000"], ["--runs", "--scheduler"]),
    ("mc", ["--scheduler", "local", "--keep-runs"], ["--keep-runs", "--scheduler"]),
    ("mc", ["--scheduler", "tcp://x"], ["--scheduler", "tcp://HOST:PORT"]),
    ("sweep", ["--snr", HUGE], ["--snr", f"{SNR_LIMIT_DB:.0f}"]),
    ("sweep", ["--snr", "20", "20"], ["--snr", "more than once"]),
    ("sweep", ["--equations", "paper", "paper"], ["--equations", "more than once"]),
    ("sweep", ["--workers", "0"], ["--workers"]),
    ("sweep", ["--grid", "eps=-1,0.05"], ["--grid eps=-1", "> 0 s"]),
    ("sweep", ["--seed", str(SEED_MAX), "--runs", "3"], ["--seed"]),
    ("sweep", ["--duration", HUGE], ["--duration"]),
    ("compare", ["--mismatch", HUGE], ["--mismatch"]),
    ("compare", ["--mismatch", "-1"], ["--mismatch"]),
    ("compare", ["--seeds", "1000000000"], ["--seeds"]),
    ("compare", ["--seeds", "0"], ["--seeds"]),
    ("compare", ["--seed", str(2**64)], ["--seed"]),
    ("compare", ["--noise-snr", HUGE], ["--noise-snr"]),
    ("compare", ["--accel-bias", HUGE], ["--accel-bias"]),
]


@pytest.mark.parametrize("command, argv, words", BAD_OPTIONS, ids=[f"{c}{' '.join(a)}"[:60] for c, a, _ in BAD_OPTIONS])
def test_every_numeric_option_has_a_range(tmp_path, monkeypatch, capsys, command, argv, words):
    monkeypatch.chdir(tmp_path)
    code, _, err = call(MAINS[command], [*argv, "--out", str(tmp_path / "x.rrd")], capsys)
    one_line(code, err, *words)
    assert list(tmp_path.iterdir()) == []  # nothing written, no MUJOCO_LOG.TXT


def test_the_mismatch_limit_is_the_timestep_rule(tmp_path, capsys):
    """The largest --mismatch keeps the estimators' scaled plant resolved by the control period."""
    top = compare_cli.mismatch_limit(PARAMS.a, PARAMS.b, PARAMS.timestep)
    from accfb_mujoco.simulation.plant import fastest_rate

    s = 1 + top
    assert fastest_rate(PARAMS.a * s, PARAMS.b * s) * PARAMS.timestep == pytest.approx(TIMESTEP_RESOLUTION, rel=1e-9)
    code, _, err = call(compare_cli.main, ["--mismatch", f"{top * 1.01:.6g}", "--out", str(tmp_path / "x.rrd")], capsys)
    one_line(code, err, f"{top:.4g}")


# ---------------------------------------------------------------------------------------------
# the model check: bad contents, forces the estimator ignores, file-system oddities

BAD_MODELS = {
    "timestep-zero": (('timestep="0.001"', 'timestep="0"'), "timestep"),
    "timestep-negative": (('timestep="0.001"', 'timestep="-0.001"'), "timestep"),
    "timestep-nan": (('timestep="0.001"', 'timestep="nan"'), "timestep"),
    "timestep-tiny": (('timestep="0.001"', 'timestep="1e-20"'), "timestep"),
    "timestep-huge": (('timestep="0.001"', 'timestep="100"'), "too large for the plant"),
    "keyframe-nan": (('qpos="0.1"', 'qpos="nan"'), "keyframe"),
    "keyframe-inf": (('qvel="-0.4"', 'qvel="inf"'), "keyframe"),
    "keyframe-huge": (('qpos="0.1"', 'qpos="1e300"'), "keyframe"),
    "keyframe-reset": (('qpos="0.1"', 'qpos="5e9"'), "reset"),
    "viscosity": (('gravity="0 0 -9.81"', 'gravity="0 0 -9.81" viscosity="0.1"'), "fluid"),
    "density-wind": (('gravity="0 0 -9.81"', 'gravity="0 0 -9.81" density="1.2" wind="1 0 0"'), "fluid"),
    "contacts": (('contype="0" conaffinity="0"\n', 'contype="1" conaffinity="1"\n'), "contact"),
    "accel-cutoff": (('site="imu"/>', 'site="imu" cutoff="1"/>'), "cutoff"),
    "position-actuator": (("</actuator>", '<position name="p" joint="slide" kp="1"/></actuator>'), "actuator"),
    "tendon-springlength": (
        (
            "<actuator>",
            '<tendon><fixed name="t" stiffness="1" springlength="0.2"><joint joint="slide" coef="1"/></fixed>'
            "</tendon><actuator>",
        ),
        "springlength",
    ),
}


def test_a_tendon_spring_on_the_slider_adds_to_its_stiffness(tmp_path):
    """The slider is the chain of one cart: a fixed tendon over its joint is a spring, as on a chain."""
    tendon = '<tendon><fixed name="t" stiffness="1.5"><joint joint="slide" coef="1"/></fixed></tendon><actuator>'
    p = load_plant(model(tmp_path, "<actuator>", tendon)).params
    assert p.stiffness == PARAMS.stiffness + 1.5 and p.mass == PARAMS.mass and p.damping == PARAMS.damping


@pytest.mark.parametrize("case", list(BAD_MODELS))
def test_bad_models_get_one_line(tmp_path, capsys, case):
    (old, new), words = BAD_MODELS[case]
    if case == "contacts":  # the cart's box and the rail can both collide
        path = tmp_path / "m.xml"
        path.write_text(GOOD.replace('contype="0" conaffinity="0"', 'contype="1" conaffinity="1"'))
        path = str(path)
    else:
        path = model(tmp_path, old, new)
    with pytest.raises(ModelError, match=words):
        load_plant(path)
    code, _, err = call(sim_cli.main, ["--model", path, "--out", str(tmp_path / "x.rrd")], capsys)
    one_line(code, err, words)


CHAIN_EDITS = {  # the slider's model checks, on a chain of two carts (once a traceback each)
    "timestep-zero": (('timestep="0.001"', 'timestep="0"'), "timestep"),
    "timestep-nan": (('timestep="0.001"', 'timestep="nan"'), "timestep"),
    "keyframe-huge": (('qpos="0.1 -0.05"', 'qpos="1e300 -0.05"'), "keyframe"),
    "keyframe-reset": (('qpos="0.1 -0.05"', 'qpos="5e9 -0.05"'), "reset"),
}


@pytest.mark.parametrize("command", ["sim", "mc"])
@pytest.mark.parametrize("case", list(CHAIN_EDITS))
def test_a_chain_model_gets_the_sliders_one_line_refusals(tmp_path, capsys, case, command):
    (old, new), words = CHAIN_EDITS[case]
    text = (default_model_path().parent / "chain2.xml").read_text()
    assert old in text
    path = tmp_path / "chain.xml"
    path.write_text(text.replace(old, new, 1))
    with pytest.raises(ModelError, match=words):
        load_plant(path)
    code, _, err = call(MAINS[command], ["--model", str(path), "--out", str(tmp_path / "x.rrd")], capsys)
    one_line(code, err, words)


COMPILED_EDITS = {  # MuJoCo terms beyond m xddot + c xdot + k x = u, set on the compiled model
    "dampingpoly": (lambda m: m.dof_dampingpoly.__setitem__((0, 0), 1.0), "nonlinear damping"),
    "stiffnesspoly": (lambda m: m.jnt_stiffnesspoly.__setitem__((0, 0), 1.0), "nonlinear stiffness"),
    "springyield": (lambda m: m.jnt_springyield.__setitem__(0, 1.0), "plastic"),
    "actuator-delay": (lambda m: m.actuator_delay.__setitem__(0, 0.01), "actuator delay"),
    "actuator-damping": (lambda m: m.actuator_damping.__setitem__(0, 1.0), "actuator damping"),
    "sensor-delay": (lambda m: m.sensor_delay.__setitem__(0, 0.01), "sensor delay"),
    "actfrclimited": (lambda m: m.jnt_actfrclimited.__setitem__(0, True), "force limit"),
    "no-springs": (lambda m: setattr(m.opt, "disableflags", mujoco.mjtDisableBit.mjDSBL_SPRING), "springs"),
    "no-dampers": (lambda m: setattr(m.opt, "disableflags", mujoco.mjtDisableBit.mjDSBL_DAMPER), "dampers"),
    "no-actuation": (lambda m: setattr(m.opt, "disableflags", mujoco.mjtDisableBit.mjDSBL_ACTUATION), "actuation"),
    "sleep": (lambda m: setattr(m.opt, "enableflags", mujoco.mjtEnableBit.mjENBL_SLEEP), "sleep"),
    "motor-group-off": (lambda m: setattr(m.opt, "disableactuator", 1), "actuator group"),
}


@pytest.mark.parametrize("case", list(COMPILED_EDITS))
def test_terms_the_estimator_ignores_are_refused(case):
    from accfb_mujoco.simulation.plant import Plant

    edit, words = COMPILED_EDITS[case]
    m = mujoco.MjModel.from_xml_path(str(default_model_path()))
    Plant(m, "shipped")  # accepted as shipped
    edit(m)
    with pytest.raises(ModelError, match=words):
        Plant(m, "edited")


def test_contacts_only_between_non_colliding_geoms_are_accepted(tmp_path):
    """The cart alone may have contype 1 when nothing has a matching conaffinity: no contact can arise."""
    path = tmp_path / "m.xml"
    path.write_text(GOOD.replace('contype="0" conaffinity="0"\n', 'contype="2" conaffinity="0"\n', 1))
    assert load_plant(path).params == dataclasses.replace(PARAMS, model_path=str(path))


def _fifo_include(tmp_path):
    os.mkfifo(tmp_path / "part.xml")
    return model(tmp_path, "<worldbody>", '<include file="part.xml"/><worldbody>')


def _fifo_mesh(tmp_path):
    os.mkfifo(tmp_path / "part.stl")
    return model(tmp_path, "<worldbody>", '<asset><mesh name="p" file="part.stl"/></asset><worldbody>')


FILES = {
    "fifo-mesh": (_fifo_mesh, "not a regular file"),
    "device-include": (lambda d: model(d, "<worldbody>", '<include file="/dev/zero"/><worldbody>'), "not a regular"),
    "directory": (lambda d: str(d), "directory"),
    "fifo": (lambda d: (os.mkfifo(d / "f.xml"), str(d / "f.xml"))[1], "not a regular file"),
    "fifo-include": (_fifo_include, "not a regular file"),
    "long-name": (lambda d: str(d / ("a" * 300 + ".xml")), "too long"),
    "not-utf8": (lambda d: os.fsdecode(bytes(d) + b"/\xff.xml"), "UTF-8"),
    "missing": (lambda d: str(d / "nope.xml"), "not found"),
    "includes-itself": (lambda d: model(d, "<worldbody>", '<include file="m.xml"/><worldbody>'), "includes itself"),
    "symlink-loop": (
        lambda d: (os.symlink(d / "b", d / "a"), os.symlink(d / "a", d / "b"), str(d / "a"))[2],
        "symbolic links",
    ),
    "empty": (lambda d: ((d / "e.xml").write_text(""), str(d / "e.xml"))[1], "cannot compile"),
}


@pytest.mark.parametrize("case", list(FILES))
def test_model_file_oddities_get_one_line(tmp_path, capsys, case):
    make, words = FILES[case]
    path = make(tmp_path)
    code, _, err = call(sim_cli.main, ["--model", path, "--out", str(tmp_path / "x.rrd")], capsys)
    one_line(code, err, words)


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads any file")
def test_unreadable_model(tmp_path, capsys):
    path = tmp_path / "m.xml"
    path.write_text(GOOD)
    path.chmod(0)
    code, _, err = call(sim_cli.main, ["--model", str(path), "--out", str(tmp_path / "x.rrd")], capsys)
    one_line(code, err, "cannot be read")


def test_a_300_character_output_name_gets_one_line(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    code, _, err = call(sim_cli.main, ["--out", "a" * 300 + ".rrd", "--duration", "0.1"], capsys)
    one_line(code, err, "too long")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("command", ["sim", "mc", "compare"])
def test_a_non_utf8_output_name_gets_one_line(tmp_path, capsys, command):
    out = os.fsdecode(bytes(tmp_path) + b"/\xff.rrd")
    code, _, err = call(
        MAINS[command], ["--out", out, "--seeds" if command == "compare" else "--duration", "1"], capsys
    )
    one_line(code, err, "--out", "UTF-8")
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------------------------------------
# divergence and conditioning

WEAK = ('stiffness="4"', 'stiffness="1e-3"')  # m = 1, c = 2, k = 1e-3: nearly unobservable


def test_conditioning_criterion_flags_the_weak_spring_only():
    sc = Scenario(equations="integral-bias")
    shipped = conditioning(PARAMS, sc)
    assert shipped.ratio == pytest.approx(1.0) and shipped.warning is None
    weak = conditioning(PARAMS.with_coefficients(stiffness=1e-3), sc)
    assert weak.ratio > 1e9 and "cond P" in weak.warning and "nearly unobservable" in weak.warning
    # a moderately different plant stays below the threshold
    assert conditioning(PARAMS.with_coefficients(damping=0.5), sc).ratio < CONDITION_RATIO_WARN


def test_a_diverging_closed_loop_warns_and_exits_3(tmp_path, capsys):
    # k = 1e-5 N/m: the integral-bias loop diverges at 0.11 s (with k = 1e-3 it no longer does since the
    # exact-ZOH weights are computed stably; its error is then 0.67 m, and the conditioning warning says why)
    path = model(tmp_path, 'stiffness="4"', 'stiffness="1e-5"')
    out = tmp_path / "x.rrd"
    code, text, err = call(
        sim_cli.main, ["--model", path, "--equations", "integral-bias", "--duration", "0.2", "--out", str(out)], capsys
    )
    assert code == EXIT_DIVERGED == 3
    assert out.is_file() and "wrote" in text
    assert any("nearly unobservable" in line and "cond P" in line for line in err), err
    assert any("run x (seed 1) diverged at t =" in line for line in err), err
    # MuJoCo 4.0.1 also reports the blow-up itself, in one line, before the loop sees it (4.0.0 did not)
    others = [line for line in err if "MuJoCo warning" not in line]
    assert len(others) == 2 and len(err) - len(others) <= 1, err


def test_a_run_mujoco_warned_about_counts_as_diverged():
    from types import SimpleNamespace

    trace = SimpleNamespace(config={"seed": 4, "diverged_runs": 0, "mujoco_warnings": 2}, u=np.zeros(3), t=np.zeros(3))
    line = sim_cli.divergence_line("r", trace)
    assert "run r (seed 4) diverged" in line and "MuJoCo warned 2 time(s)" in line
    assert sim_cli.divergence_line("r", SimpleNamespace(config={"seed": 4, "diverged_runs": 0}, u=None, t=None)) is None


def test_a_stable_run_exits_0_without_warnings(tmp_path, capsys):
    code, _, err = call(sim_cli.main, ["--duration", "0.2", "--out", str(tmp_path / "x.rrd")], capsys)
    assert code == 0 and err == []


def test_mc_counts_and_marks_diverged_runs(tmp_path, capsys):
    path = model(tmp_path, *WEAK)
    argv = ["--model", path, "--equations", "integral-bias", "--runs", "2", "--duration", "0.2", "--noise-snr", "25"]
    code, text, err = call(mc_cli.mc_main, [*argv, "--out", str(tmp_path / "mc.rrd")], capsys)
    assert code == 0
    assert "2 of 2 runs diverged" in text and any("2 of 2 runs diverged" in line for line in err)


def test_an_unstable_baseline_in_closed_loop_each_is_a_result(tmp_path, monkeypatch, capsys):
    """c and k 90 % low in every estimator: some loops diverge; the command still succeeds and says which."""
    monkeypatch.setattr(compare_cli, "metrics_table", lambda *args, **kwargs: "(table)")
    # the loops diverge within 0.13 s: a recorded run just past the start of the RMS window shows it
    short = compare_cli.scenario
    monkeypatch.setattr(compare_cli, "scenario", lambda **fields: short(duration=RMS_WINDOW[0] + 0.1, **fields))
    out = tmp_path / "c.rrd"
    # the recorded run (seed 1) is what loses estimators; the error bars' seeds need not be the default 200
    argv = ["--closed-loop-each", "--mismatch", "-0.9", "--seeds", "2", "--out", str(out)]
    code, text, err = call(compare_cli.main, argv, capsys)
    assert code == 0 and out.is_file()
    assert "unstable" in text
    assert len(err) == 1 and "estimators lost the recorded run" in err[0] and "Kalman" in err[0]


# ---------------------------------------------------------------------------------------------
# MuJoCo's messages


def test_mujoco_warnings_are_one_line_counted_and_write_no_log(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    messages.install("test")
    before = messages.count()
    plant = load_plant()
    plant.reset(10 * MAX_VALUE, 0.0)  # past MuJoCo's bound: it warns and resets the state
    plant.step(np.zeros(1), 1)
    err = capsys.readouterr().err.strip().splitlines()
    assert messages.count() == before + 1
    assert len(err) == 1 and err[0].startswith("test: MuJoCo warning: ") and "QPOS" in err[0]
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()
    config = run_batch(plant, Scenario(duration=0.1), [1], 0.0, lambda step: None)
    assert config["mujoco_warnings"] == 0


def test_the_repository_tracks_no_mujoco_log():
    root = Path(__file__).resolve().parents[1]
    assert "MUJOCO_LOG.TXT" in (root / ".gitignore").read_text().split()
    assert not (root / "MUJOCO_LOG.TXT").exists()


# ---------------------------------------------------------------------------------------------
# figures mode, defaults, help, tables


@pytest.mark.parametrize(
    "argv",
    [
        ["--seed", "3"],
        ["--accel-bias", "0.2"],
        ["--duration", "3"],
        ["--equations", "paper"],
        ["--law", "paper"],
        ["--windows", "3"],
    ],
)
def test_figures_mode_refuses_options_it_does_not_honour(tmp_path, capsys, argv):
    code, _, err = call(sim_cli.main, ["--out-dir", str(tmp_path), *argv], capsys)
    one_line(code, err, argv[0], "--out")
    assert list(tmp_path.iterdir()) == []


def _parsers():
    return {
        "sim": sim_cli.build_parser(),
        "mc": mc_cli.mc_parser(),
        "sweep": sweep_cli.sweep_parser(),
        "compare": compare_cli.parser(),
    }


def test_defaults_come_from_the_scenario_dataclass():
    from accfb_mujoco.cli.inputs import OPTION_OF
    from accfb_mujoco.simulation.scenario import setting_defaults

    fields = setting_defaults()
    for name, parser in _parsers().items():
        for action in parser._actions:
            field = next((f for f, o in OPTION_OF.items() if o in action.option_strings), None)
            noisy = {("mc", "noise_snr_db"), ("sweep", "noise_snr_db"), ("sweep", "equations")}
            if field is None or (name, field) in noisy:
                continue  # accfb-mc and accfb-sweep are noisy by definition; accfb-sweep compares several sets
            assert action.default == fields[field], (name, action.option_strings)


def test_same_option_same_choices_and_help_default_in_every_command():
    """Every command offers the same choices of an option, except --equations general: the general
    estimator on the slider, in accfb-sim and accfb-mc only (accfb-sweep and accfb-compare run the
    slider's equation sets)."""
    from accfb_mujoco.numerics.general_slider import GENERAL

    seen: dict[str, tuple] = {}
    metavars: dict[str, str] = {}
    general = set()
    for name, parser in _parsers().items():
        for action in parser._actions:
            if action.choices and action.option_strings:
                opt = action.option_strings[0]
                choices = tuple(action.choices)
                if opt == "--equations" and GENERAL in choices:
                    general.add(name)
                    choices = tuple(c for c in choices if c != GENERAL)
                assert seen.setdefault(opt, choices) == choices, opt
            if action.metavar and action.option_strings:
                opt = action.option_strings[0]
                assert metavars.setdefault(opt, action.metavar) == action.metavar, opt
    assert {"sim", "mc"} <= general


def test_help_reads_the_model_instead_of_hard_coding_it():
    text = sim_cli.build_parser().format_help()
    flat = " ".join(text.split())
    assert f"{PARAMS.timestep:g} s in the shipped model" in flat
    assert f"{PARAMS.x0:g} m in the shipped model" in flat and f"{PARAMS.xdot0:g} m/s in the shipped model" in flat
    source = (Path(sim_cli.__file__)).read_text()
    for literal in ("1 ms", "0.1 m", "-0.4 m/s", "0 -> 1 m"):
        assert literal not in source


def test_figures_mode_guard_is_not_tripped_by_the_defaults(tmp_path):
    parser = sim_cli.build_parser()
    args = parser.parse_args(["--out-dir", str(tmp_path), "--spawn"])
    assert sim_cli._figures_mode_refusals(args, parser) == []


def test_scenario_refuses_huge_values_without_a_model():
    for field, value in (
        ("accel_bias", 1e308),
        ("x0", 1e308),
        ("xdot0", -1e308),
        ("noise_snr_db", 1e308),
        ("seed", SEED_MAX + 1),
        ("windows", MAX_WINDOWS + 1),
    ):
        with pytest.raises(ValueError) as info:
            Scenario(**{field: value})
        assert info.value.field == field
    assert np.isfinite(mujoco.mjMAXVAL)
