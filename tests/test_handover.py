"""The hand-over every estimator on the window driver shares (numerics/handover.py)."""

import math

import numpy as np

from accfb_mujoco.numerics.handover import Handover, InitialState


def test_the_cross_fade_blends_the_mixed_fields_and_takes_the_dominant_windows_own():
    solutions = {0: (1.0, 10.0, "x0 of 0", "start 0"), 1: (3.0, 20.0, "x0 of 1", "start 1")}
    fade = Handover(solutions.__getitem__, mixed=(0, 1), own=(3,), x0=(2,), integral=0, missing=(None,))
    assert fade.estimate(None) is None
    assert fade.estimate((0, None, 1.0)) == solutions[0]
    assert fade.estimate((0, 1, 0.75)) == (0.75 * 1.0 + 0.25 * 3.0, 0.75 * 10.0 + 0.25 * 20.0, "x0 of 0", "start 0")
    # below 1/2 the new window dominates: its own fields; the run's x(0) stays the oldest's
    assert fade.estimate((0, 1, 0.25)) == (0.25 * 1.0 + 0.75 * 3.0, 0.25 * 10.0 + 0.75 * 20.0, "x0 of 0", "start 1")


def test_x0_is_the_first_windows_until_it_ends_then_frozen_as_a_copy():
    nan = (math.nan,)
    x0 = InitialState(nan)
    own = np.array([1.0, 2.0])
    assert x0.of(0, (own,))[0] is own and x0.of(1, (own,)) is nan
    x0.window_ends(1, (own,))  # a younger window ending freezes nothing
    assert x0.frozen is None
    x0.window_ends(0, (own,))
    own[:] = -1.0  # a reused buffer: the frozen value is a copy
    assert np.array_equal(x0.of(1, (np.zeros(2),))[0], [1.0, 2.0])
    x0.window_ends(0, lambda: (np.zeros(2),))  # only the first end freezes
    assert np.array_equal(x0.of(0, (np.zeros(2),))[0], [1.0, 2.0])


def test_a_restart_carries_the_ending_windows_integral_and_a_first_start_the_estimates():
    solutions = {0: (5.0, np.array([1.0])), 1: (7.0, np.array([2.0]))}
    hand = Handover(solutions.__getitem__, mixed=(0,), own=(), x0=(1,), integral=0, missing=(math.nan,))
    opened = []
    hand.start([(0, True), (1, False)], 2.0, (9.0, None), 0.0, lambda j, t, v: opened.append((j, t, v)))
    assert opened == [(0, 2.0, 5.0), (1, 2.0, 9.0)]
    assert np.array_equal(hand.initial.frozen[0], [1.0])  # the first window's end froze its x(0)
    hand.start([(1, False)], 3.0, None, 0.0, lambda j, t, v: opened.append((j, t, v)))  # blind: zero
    assert opened[-1] == (1, 3.0, 0.0)
