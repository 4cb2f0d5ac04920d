"""The hand-over every estimator on the window driver shares (numerics/handover.py)."""

import math

import numpy as np

from accfb_mujoco.numerics.handover import CrossFade, InitialState


def test_the_cross_fade_blends_the_mixed_fields_and_takes_the_dominant_windows_own():
    solutions = {0: (1.0, 10.0, "x0 of 0", "start 0"), 1: (3.0, 20.0, "x0 of 1", "start 1")}
    fade = CrossFade(solutions.__getitem__, mixed=(0, 1), own=(3,))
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
