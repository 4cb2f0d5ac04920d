"""One trace for every model: arrays (runs, instants, carts); the slider's figure reads its view of one cart."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from accfb_mujoco.simulation.loop import simulate, simulate_batch, simulate_trace
from accfb_mujoco.simulation.plant import load_plant
from accfb_mujoco.simulation.scenario import Scenario
from accfb_mujoco.simulation.trace import PER_RUN, CartView, Trace

MODELS = Path(__file__).resolve().parents[1] / "models"


def _shapes(tr: Trace, runs: int, carts: int, sensors: int) -> None:
    K1 = tr.t.size
    for name in PER_RUN:
        a = getattr(tr, name)
        if name in ("u", "est_window_start"):
            assert a.shape == (runs, K1), name
        elif name in ("y_true", "y_meas", "dropped", "est_bias"):
            assert a.shape == (runs, K1, sensors), name
        else:
            assert a.shape == (runs, K1, carts), name
    assert tr.x_ref.shape == tr.xdot_ref.shape == (K1, carts)
    assert tr.xddot_ref.shape == tr.x_int_ref.shape == tr.est_valid.shape == (K1,)
    assert tr.x0.shape == tr.xdot0.shape == (carts,)
    assert tr.dropped.dtype == bool


def test_the_slider_and_a_chain_give_the_same_trace():
    sc = Scenario(duration=0.5, noise_snr_db=25.0, drop_rate=0.05, error_bars=False)  # PER_RUN: no std
    slider = simulate_trace(load_plant(n_runs=2), sc, [1, 2])
    _shapes(slider, 2, 1, 1)
    chain = simulate_trace(
        load_plant(MODELS / "chain3.xml", n_runs=2),
        Scenario.for_chain(duration=1.0, eps=0.5, t_max=2.0, noise_snr_db=25.0, drop_rate=0.05, error_bars=False),
        seeds=[1, 2],
    )
    _shapes(chain, 2, 3, chain.y_true.shape[2])
    for tr in (slider, chain):  # a dropped sample reads NaN, and only where dropped
        np.testing.assert_array_equal(np.isnan(tr.y_meas), tr.dropped)
        assert tr.dropped.any()
        assert [run["seed"] for run in tr.runs] == [1, 2]


def test_the_slider_figure_is_the_view_of_one_cart():
    """simulate() is run 0 of cart 0 of the trace, every array equal (==); the batch's views are its runs."""
    sc = Scenario(duration=0.5, noise_snr_db=25.0, drop_rate=0.05, seed=3, error_bars=False)  # PER_RUN: no std
    tr = simulate_trace(load_plant(), sc, [3])
    one = simulate(load_plant(), sc)
    assert isinstance(one, CartView)
    for name in PER_RUN:
        index = (0,) if getattr(tr, name).ndim == 2 else (0, slice(None), 0)
        np.testing.assert_array_equal(getattr(one, name), getattr(tr, name)[index], err_msg=name)
    np.testing.assert_array_equal(one.x_ref, tr.x_ref[:, 0])
    assert (one.x0, one.xdot0) == (tr.x0[0], tr.xdot0[0])
    assert one.config["seed"] == 3 and one.config["dropped_samples"] == int(tr.dropped.sum()) > 0
    batch = simulate_batch(load_plant(n_runs=3), sc, [1, 2, 3])
    for name in PER_RUN:  # run 2 of the batch is seed 3 alone, bit for bit
        np.testing.assert_array_equal(getattr(batch[2], name), getattr(one, name), err_msg=name)
    assert batch[2].config["realised_snr_db"] == one.config["realised_snr_db"]


def test_a_chain_view_is_one_cart_of_the_trace():
    tr = simulate_trace(load_plant(MODELS / "chain2.xml"), Scenario.for_chain(duration=1.5, eps=0.5, t_max=2.0))
    for cart in range(tr.n_carts):
        v = tr.view(0, cart)
        np.testing.assert_array_equal(v.x, tr.x[0, :, cart])
        np.testing.assert_array_equal(v.est_xdot, tr.est_xdot[0, :, cart])
        np.testing.assert_array_equal(v.y_meas, tr.y_meas[0, :, 0])  # the chain's one accelerometer
    # the controlled cart's reference acceleration is the derivative of its reference velocity
    ci, h = tr.controlled, tr.t[1] - tr.t[0]
    slope = np.gradient(tr.xdot_ref[:, ci], h)
    assert np.max(np.abs(slope[1:-1] - tr.xddot_ref[1:-1])) < 1e-4 * max(1.0, np.max(np.abs(tr.xddot_ref)))
