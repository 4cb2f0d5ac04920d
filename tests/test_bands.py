"""The predicted ±2σ lines of the figure: drawn where a standard deviation exists, read back exactly."""

from __future__ import annotations

from dataclasses import asdict, replace
from types import SimpleNamespace

import numpy as np
import pytest

from accfb_mujoco import recording
from accfb_mujoco.recording.figure import BAND, BANDS, band_series, series_of, trace_of
from accfb_mujoco.simulation.loop import Scenario, simulate
from accfb_mujoco.simulation.plant import load_plant

STD = ("est_x_int_std", "est_x_std", "est_xdot_std", "est_x0_std", "est_xdot0_std")


@pytest.fixture(scope="module")
def run():
    # without the loop's own standard deviations (tests/test_error_bars.py has those): made up here
    return simulate(load_plant(), Scenario(duration=0.4, noise_snr_db=25.0, seed=3, error_bars=False))


def with_std(view, scale: float):
    """The run with made-up standard deviations: scale / (1 + t) in every field, NaN before eps."""
    std = np.where(view.est_valid, scale / (1.0 + view.t), np.nan)
    return SimpleNamespace(**(asdict(view) | {name: std * (1 + i) for i, name in enumerate(STD)}))


def test_a_run_without_standard_deviations_draws_no_band(run):
    assert band_series(run) == {}
    assert not any(path.endswith(BAND) for path in series_of(run))


def test_a_noise_free_run_draws_no_band(run):
    assert band_series(with_std(run, 0.0)) == {}  # std 0: nothing to draw


def test_the_band_is_two_sigma_around_zero_or_the_estimate(run):
    tr = with_std(run, 1e-3)
    s = band_series(tr)
    v = run.est_valid
    assert len(s) == 2 * len(BANDS)
    for path, (field, centre) in BANDS.items():
        t, hi = s[f"{path}/plus_2sigma"]
        _, lo = s[f"{path}/minus_2sigma"]
        np.testing.assert_array_equal(t, run.t[v])
        mid = 0.0 if centre is None else getattr(run, centre)[v]
        np.testing.assert_allclose(hi - mid, 2 * getattr(tr, field)[v], rtol=1e-12)
        np.testing.assert_allclose(mid - lo, 2 * getattr(tr, field)[v], rtol=1e-12)


def test_the_band_is_recorded_named_in_the_titles_and_read_back(run, tmp_path):
    tr = with_std(run, 1e-3)
    path = recording.write(tr, tmp_path / "bands.rrd")
    back = recording.load(path)
    for p in BANDS:
        assert f"{p}/plus_2sigma" in back.series and f"{p}/minus_2sigma" in back.series
    titles = {v["origin"]: v["name"] for v in recording.blueprint_layout(path)["views"].values()}
    assert titles["panels/05_position_estimation_error"].endswith("error green, ±2σ grey")
    assert titles["panels/11_initial_position_estimate"].endswith("estimate red, true blue, ±2σ grey")
    old = trace_of(back.series, {})
    v = run.est_valid
    for field, _ in BANDS.values():
        np.testing.assert_allclose(getattr(old, field)[v], getattr(tr, field)[v], rtol=1e-6)
        assert np.isnan(getattr(old, field)[~v]).all()


def test_without_a_band_the_titles_do_not_name_one(run, tmp_path):
    path = recording.write(run, tmp_path / "plain.rrd")
    titles = [v["name"] for v in recording.blueprint_layout(path)["views"].values()]
    assert not any("2σ" in t for t in titles)
    assert trace_of(recording.load(path).series, {}).est_x_std is None


def test_monte_carlo_draws_the_mean_predicted_band_and_the_coverage(tmp_path):
    from dataclasses import replace

    from accfb_mujoco.numerics.statistics import SIGNALS
    from accfb_mujoco.recording.montecarlo import write_mc
    from accfb_mujoco.simulation.montecarlo import run_monte_carlo

    result, _ = run_monte_carlo(Scenario(duration=0.3, noise_snr_db=25.0, error_bars=False), 4)  # made-up bands
    t = result.t
    std = np.where(t >= 0.05, 1e-2 / (1 + t), np.nan)
    inside = np.where(t >= 0.05, 0.75 + 0.2 * (t > 0.1), np.nan)
    banded = replace(result, predicted_std={"x_err": std, "x0_hat": std}, coverage={"x_err": inside})
    path = write_mc(banded, tmp_path / "mc.rrd", SIGNALS, "summary")
    back = recording.load(path).series
    ok = np.isfinite(std)
    np.testing.assert_allclose(back["mc/x_err/plus_2sigma"][1], 2 * std[ok])
    np.testing.assert_allclose(back["mc/x0_hat/minus_2sigma"][1], result.true["x0"] - 2 * std[ok])
    np.testing.assert_allclose(back["coverage/x_err/inside"][1], inside[ok])
    assert (back["coverage/x_err/nominal"][1] == 0.95).all()
    layout = recording.blueprint_layout(path)
    names = {v["origin"]: v["name"] for v in layout["views"].values()}
    assert names["mc/x_err"].endswith("mean predicted ±2σ grey")
    assert "±2σ" not in names["mc/xdot_err"]  # no prediction given for it
    lo, hi = next(v for v in layout["views"].values() if v["origin"] == "coverage/x_err")["y_range"]
    assert lo < 0.75 and 1.0 < hi  # the lowest fraction and 1 show
    plain = write_mc(result, tmp_path / "plain.rrd", SIGNALS, "summary")
    assert not any("overage" in (c["name"] or "") for c in recording.blueprint_layout(plain)["containers"].values())


def test_the_identification_tab_draws_the_standard_errors(tmp_path):
    sc = Scenario(duration=1.0, noise_snr_db=25.0, seed=1, equations="integral", identify=True)
    view = simulate(load_plant(), sc)
    std = {
        f"{f}_std": np.full(view.t.size, 0.01 * (i + 1))
        for i, f in enumerate(("id_mass", "id_damping", "id_stiffness"))
    }
    tr = SimpleNamespace(**(asdict(view) | std))
    path = recording.write(tr, tmp_path / "id.rrd")
    back = recording.load(path).series
    t, est = back["identification/stiffness/estimate"]
    t2, hi = back["identification/stiffness/plus_2sigma"]
    np.testing.assert_array_equal(t, t2)
    np.testing.assert_allclose(hi - est, 0.06, rtol=1e-9)
    names = [v["name"] for v in recording.blueprint_layout(path)["views"].values()]
    assert any(n.startswith("Stiffness k̂ (N/m): estimate red, true blue, ±2σ grey") for n in names)
    no_errors = {f"{f}_std": None for f in ("id_mass", "id_damping", "id_stiffness", "id_bias")}
    plain = recording.write(replace(view, **no_errors), tmp_path / "plain.rrd")  # the loop's own removed
    series = recording.load(plain).series
    assert not any(p.startswith("identification/") and p.endswith("2sigma") for p in series)
    # the state estimates of the self-tuning estimator carry their own standard deviations: banded
    assert "panels/05_position_estimation_error/plus_2sigma" in series


def test_a_chain_draws_each_carts_band(tmp_path):
    from dataclasses import fields, replace

    from accfb_mujoco.model_files import model_file
    from accfb_mujoco.recording import chain
    from accfb_mujoco.simulation.chain_loop import run_chain

    plant = load_plant(model_file("chain2"))
    tr = run_chain(plant, replace(Scenario.for_chain(), duration=2.5))
    std = np.where(tr.est_valid[None, :, None], 1e-3 / (1 + tr.t)[None, :, None], np.nan) * np.ones_like(tr.est_x)
    banded = SimpleNamespace(
        **({f.name: getattr(tr, f.name) for f in fields(tr)} | {"est_x_std": std, "est_xdot_std": 2 * std})
    )
    path = chain.write(banded, tmp_path / "chain.rrd")
    back = recording.load(path).series
    joints = tr.config["joints"]
    for k, j in enumerate(joints):
        t, hi = back[f"state/{j}/velocity_error/plus_2sigma"]
        np.testing.assert_allclose(hi, 4 * std[0, tr.est_valid, k])
        assert f"state/{j}/position_error/minus_2sigma" in back
    names = [v["name"] for v in recording.blueprint_layout(path)["views"].values()]
    assert f"{joints[0]}: position error x − x̂ (m): error green, ±2σ grey" in names
    plain = recording.load(chain.write(tr, tmp_path / "plain.rrd")).series
    assert not any(p.endswith("2sigma") for p in plain)
