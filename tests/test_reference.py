import numpy as np
import pytest

from accfb_mujoco.numerics.reference import Multisine, PeriodicRestToRest, RestToRest, make_reference


def test_rest_to_rest_endpoints_and_hold():
    ref = RestToRest(distance=1.0, duration=1.0)
    r = ref(np.array([0.0, 1.0, 1.5, 2.0]))
    np.testing.assert_allclose(r.x, [0.0, 1.0, 1.0, 1.0], atol=1e-15)
    np.testing.assert_allclose(r.xdot, 0.0, atol=1e-15)
    np.testing.assert_allclose(r.xddot, 0.0, atol=1e-12)
    # the quintic's integral over the move is D T / 2, then the hold adds D (t - T): 1.5 m*s at 2 s
    np.testing.assert_allclose(r.x_int, [0.0, 0.5, 1.0, 1.5], atol=1e-15)
    assert ref(0.5).xdot == pytest.approx(1.875)


def test_derivatives_and_integral_are_consistent():
    ref = RestToRest(distance=0.7, duration=1.3, start=0.2)
    t = np.linspace(0.0, 2.0, 200001)
    r = ref(t)
    h = t[1] - t[0]
    # central differences of the closed forms, O(h^2), away from the jerk's steps at 0 and T
    smooth = (np.abs(t - 1.3) > 2 * h) & (t > 2 * h) & (t < t[-1] - h)
    np.testing.assert_allclose(np.gradient(r.x, h)[smooth], r.xdot[smooth], atol=1e-8)
    np.testing.assert_allclose(np.gradient(r.xdot, h)[smooth], r.xddot[smooth], atol=5e-8)
    # trapezoidal integral of x against the closed-form integral
    trap = np.concatenate([[0.0], np.cumsum(0.5 * h * (r.x[1:] + r.x[:-1]))])
    np.testing.assert_allclose(trap, r.x_int, atol=1e-10)


def test_bad_duration_is_refused():
    with pytest.raises(ValueError, match="duration"):
        RestToRest(duration=0.0)


def test_periodic_reference_is_consistent_and_repeats():
    ref = PeriodicRestToRest(distance=1.0, move=1.0, hold=1.0)
    t = np.linspace(0.0, 12.0, 1_200_001)
    h = t[1] - t[0]
    r = ref(t)
    np.testing.assert_allclose(ref(np.array([0.0, 1.0, 2.0, 3.0, 4.0, 5.5])).x, [0, 1, 1, 0, 0, 1], atol=1e-15)
    kinks = np.zeros_like(t, dtype=bool)
    for knot in np.arange(0.0, 12.5, 1.0):
        kinks |= np.abs(t - knot) <= 2 * h
    smooth = ~kinks & (t > 2 * h) & (t < t[-1] - h)
    np.testing.assert_allclose(np.gradient(r.x, h)[smooth], r.xdot[smooth], atol=2e-8)
    np.testing.assert_allclose(np.gradient(r.xdot, h)[smooth], r.xddot[smooth], atol=1e-7)
    trap = np.concatenate([[0.0], np.cumsum(0.5 * h * (r.x[1:] + r.x[:-1]))])
    np.testing.assert_allclose(trap, r.x_int, atol=1e-9)
    # a whole period adds D (move + hold) = 2 m*s
    assert ref(8.0).x_int - ref(4.0).x_int == pytest.approx(2.0)


def test_the_probe_starts_at_zero_has_its_rms_and_closed_forms_that_agree():
    probe = Multisine(rms=0.3, f_min=0.2, f_max=3.0)
    t = np.linspace(0.0, 20.0, 200_001)
    h = t[1] - t[0]
    r = probe(t)
    assert r.x[0] == 0.0 and r.x_int[0] == 0.0  # it leaves the reference's start where it was
    # Schroeder's phases -pi i (i - 1) / 8: their sines sum to 0, their cosines weigh the initial velocity
    i = np.arange(1, 9)
    w = 2 * np.pi * np.geomspace(0.2, 3.0, 8)
    assert np.sum(np.sin(-np.pi * i * (i - 1) / 8)) == pytest.approx(0.0, abs=1e-14)
    assert r.xdot[0] == pytest.approx(0.3 * np.sqrt(2 / 8) * np.sum(w * np.cos(-np.pi * i * (i - 1) / 8)), rel=1e-12)
    # Schroeder's phases keep the peaks below those of 8 sinusoids in phase (crest sqrt(2 n) = 4): 3.16 in 20 s
    assert np.max(np.abs(r.x)) < 3.5 * probe.rms
    # central differences and the trapezoid are O(h^2): measured 2.4e-6, 4.0e-5 and 6.0e-9 at h = 1e-4 s
    np.testing.assert_allclose(np.gradient(r.x, h)[1:-1], r.xdot[1:-1], atol=5e-6)
    np.testing.assert_allclose(np.gradient(r.xdot, h)[1:-1], r.xddot[1:-1], atol=1e-4)
    trap = np.concatenate([[0.0], np.cumsum(0.5 * h * (r.x[1:] + r.x[:-1]))])
    np.testing.assert_allclose(trap, r.x_int, atol=1.2e-8)
    # the offsets cancel: it oscillates about 0; its RMS over a long span is the one asked for
    long = probe(np.arange(0.0, 2000.0, 0.01))
    assert abs(np.mean(long.x)) < 0.01 * probe.rms
    assert np.sqrt(np.mean(long.x**2)) == pytest.approx(probe.rms, rel=0.02)
    # its frequencies are the band's ends and points between: none outside
    spectrum = np.abs(np.fft.rfft(long.x - np.mean(long.x)))
    freqs = np.fft.rfftfreq(long.x.size, 0.01)
    outside = (freqs < 0.19) | (freqs > 3.1)
    assert spectrum[outside].max() < 0.05 * spectrum.max()


def test_a_probed_reference_is_the_sum_and_no_probe_is_the_reference_itself():
    probe = Multisine(rms=0.1, f_min=0.5, f_max=4.0)
    t = np.linspace(0.0, 6.0, 601)
    base, p, both = PeriodicRestToRest()(t), probe(t), make_reference("periodic", probe)(t)
    for name in ("x", "xdot", "xddot", "x_int"):
        np.testing.assert_array_equal(getattr(both, name), getattr(base, name) + getattr(p, name))
    assert make_reference("step", Multisine(0.0, 0.2, 3.0)) == RestToRest()


@pytest.mark.parametrize(
    "rms, f_min, f_max, words",
    [
        (-0.1, 0.2, 3.0, "RMS"),
        (np.nan, 0.2, 3.0, "finite"),
        (0.1, 0.0, 3.0, "0 < f_min"),
        (0.1, 3.0, 1.0, "f_min < f_max"),
        (0.1, 0.2, np.inf, "finite"),
    ],
)
def test_a_bad_probe_is_refused(rms, f_min, f_max, words):
    with pytest.raises(ValueError, match=words):
        Multisine(rms, f_min, f_max)
