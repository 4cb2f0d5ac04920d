"""The reproduced figures meet their bounds, read back from the .rrd files that bare accfb-sim wrote.

The README claims noise-free errors of order 1e-13 with the default exact-ZOH quadrature; the
bounds here are within 100x of that, so that a silent fall-back to the trapezoid (1e-6) fails.
"""

import numpy as np
import pytest

from accfb_mujoco.numerics.metrics import error_figures

P = "panels/"


# noise-free figures claimed in the README (about 1e-13 m, 2e-13 m/s, 1e-13 m*s, 4e-13 m, 5e-13 m/s), x 100
EXACT = dict(max_x_err=1e-11, max_xdot_err=2e-11, max_x_int_err=1e-11, max_x0_err=4e-11, max_xdot0_err=6e-11)


def _exact(f) -> None:
    for name, bound in EXACT.items():
        assert getattr(f, name) <= bound, (name, getattr(f, name))


def test_fig2_noise_free_exact_law(fig2):
    f = error_figures(fig2.trace())
    sc = fig2.config["scenario"]
    assert f.first_estimate_time == pytest.approx(sc["eps"])
    _exact(f)
    assert f.max_tracking_err <= 0.025
    t, e = fig2[P + "06_position_tracking_error/error"]
    assert t[-1] == pytest.approx(sc["duration"]) and abs(e[-1]) <= 1e-3


def test_fig2_printed_law_estimates_as_well_and_its_tracking_is_reported(fig2, fig2_paper_law):
    f = error_figures(fig2_paper_law.trace())
    _exact(f)
    assert fig2_paper_law.config["scenario"]["law"] == "paper"
    # eq. (13) as printed leaves a residual forcing: it tracks visibly worse than the exact law
    assert f.max_tracking_err > 2 * error_figures(fig2.trace()).max_tracking_err


def test_fig3_25db_stays_stable_and_tracks(fig3):
    f = error_figures(fig3.trace())
    assert fig3.config["scenario"]["noise_snr_db"] == 25.0
    assert f.rms_x_err <= 0.03
    assert f.max_tracking_err <= 0.1
    t, x = fig3[P + "04_position/true"]
    assert np.all(np.isfinite(x)) and np.max(np.abs(x)) < 2.0


def test_fig3_noise_has_the_requested_snr(fig2, fig3):
    """sigma is set against the noise-free run's signal (Fig. 2 is that run)."""
    _, measured = fig3[P + "10_acceleration/measured"]
    _, true = fig3[P + "10_acceleration/true"]
    _, clean = fig2[P + "10_acceleration/true"]
    noise = measured - true
    realised = 10 * np.log10(np.sum(clean**2) / np.sum(noise**2))
    assert realised == pytest.approx(25.0, abs=0.3)
    assert fig3.config["realised_snr_db"] == pytest.approx(realised, abs=1e-9)
    # the noisy force feeds through into the acceleration: the loop's own SNR is higher
    closed_loop = 10 * np.log10(np.sum(true**2) / np.sum(noise**2))
    assert fig3.config["closed_loop_snr_db"] == pytest.approx(closed_loop, abs=1e-9) and closed_loop > realised
