import numpy as np
import pytest

from accfb_mujoco.numerics.controller import PidController, PidGains
from accfb_mujoco.numerics.estimator import Estimate
from accfb_mujoco.numerics.reference import ReferenceSample

M, C, K = 1.0, 2.0, 4.0


def _est(x_int, x, xdot):
    z = np.zeros(1)
    return Estimate(np.atleast_1d(x_int), np.atleast_1d(x), np.atleast_1d(xdot), z, z, z, z, 0.0)


def _ref(x=0.0, xdot=0.0, xddot=0.0, x_int=0.0):
    return ReferenceSample(x=np.float64(x), xdot=np.float64(xdot), xddot=np.float64(xddot), x_int=np.float64(x_int))


def test_gains_from_a_triple_pole_at_minus_five():
    g = PidGains.from_poles((-5.0, -5.0, -5.0))
    assert (g.k2, g.k1, g.k0) == pytest.approx((15.0, 75.0, 125.0))


@pytest.mark.parametrize("law", ["exact", "paper"])
def test_closed_loop_poles_are_the_placed_ones(law):
    poles = (-3.0, -5.0, -7.0)
    ctrl = PidController(M, C, K, PidGains.from_poles(poles), law)
    # u is linear in the state [int x, x, xdot] for a zero reference: probe it column by column
    gains = [ctrl(_ref(), _est(*np.eye(3)[i]))[0] for i in range(3)]
    # d/dt [int x, x, xdot] = [x, xdot, (u - c xdot - k x) / m]
    A = np.array([[0, 1, 0], [0, 0, 1], [gains[0] / M, (gains[1] - K) / M, (gains[2] - C) / M]])
    np.testing.assert_allclose(np.sort(np.linalg.eigvals(A).real), sorted(poles), atol=2e-13)


def test_exact_law_tracks_perfectly_and_the_printed_law_leaves_a_residual():
    g = PidGains.from_poles()
    ref = _ref(x=0.3, xdot=1.2, xddot=-2.0, x_int=0.1)
    on_ref = _est(0.1, 0.3, 1.2)  # estimate equal to the reference: zero tracking error
    for law, residual in (("exact", 0.0), ("paper", -C / M * 1.2 - K / M * 0.3)):
        u = PidController(M, C, K, g, law)(ref, on_ref)[0]
        xddot = (u - C * 1.2 - K * 0.3) / M
        assert xddot - ref.xddot == pytest.approx(residual, abs=1e-12)


def test_feedforward_only_before_epsilon():
    ref = _ref(x=0.3, xdot=1.2, xddot=-2.0)
    assert PidController(M, C, K, PidGains.from_poles(), "exact")(ref, None)[0] == pytest.approx(-2 + 2 * 1.2 + 4 * 0.3)
    assert PidController(M, C, K, PidGains.from_poles(), "paper")(ref, None)[0] == pytest.approx(-2.0)


def test_bad_inputs_are_refused():
    with pytest.raises(ValueError, match="poles"):
        PidGains.from_poles((-1.0, 2.0, -3.0))
    with pytest.raises(ValueError, match="law"):
        PidController(M, C, K, PidGains.from_poles(), "magic")
