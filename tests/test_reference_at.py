"""The references' closed form at one time on plain floats (``at``, the live core's) is the array
form's value bit for bit, and the PID's per-instant plan from it is the offline plan's."""

import numpy as np
import pytest

from accfb_mujoco.numerics.reference import PeriodicRestToRest, RestToRest
from accfb_mujoco.simulation.controllers import pid_tracking
from accfb_mujoco.simulation.plant import load_plant
from accfb_mujoco.simulation.scenario import Scenario

REFERENCES = {
    "step": RestToRest(),
    "step, moved": RestToRest(distance=-0.3, duration=0.7, start=0.2),
    "periodic": PeriodicRestToRest(),
    "periodic, short hold": PeriodicRestToRest(distance=0.5, move=0.8, hold=0.3),
}


def times() -> np.ndarray:
    """The loops' grids (1 and 2 ms) over 20 s, and seeded random times: s**3 and s**4 go through
    numpy's power ufunc, whose bits differ from Python's pow on some 5 % of them."""
    rng = np.random.default_rng(19)
    return np.concatenate([np.arange(20001) * 1e-3, np.arange(10001) * 2e-3, rng.random(20000) * 20.0])


@pytest.mark.parametrize("name", REFERENCES)
def test_the_closed_form_on_floats_is_the_array_forms_bit_for_bit(name):
    ref, t = REFERENCES[name], times()
    whole = ref(t)
    got = np.array([ref.at(x) for x in t.tolist()])
    for i, field in enumerate(("x", "xdot", "xddot", "x_int")):
        assert np.array_equal(got[:, i], getattr(whole, field)), field
    assert all(type(v) is float for v in ref.at(0.3))


@pytest.mark.parametrize("sc", [Scenario(), Scenario(reference="periodic", law="paper")], ids=["step", "periodic"])
def test_the_pids_instant_at_t_is_its_plans_row(sc):
    offline, live = pid_tracking(load_plant(), sc), pid_tracking(load_plant(), sc)
    t = np.arange(4001) * 1e-3
    _, rows = offline.plan(t, 1)
    assert [live.at(x) for x in t.tolist()] == rows  # floats, ==


def test_a_probed_reference_has_no_float_form_and_is_planned():
    sc = Scenario(identify=True, probe_rms=0.05)
    offline, live = pid_tracking(load_plant(), sc), pid_tracking(load_plant(), sc)
    assert not hasattr(live.reference, "at")
    t = np.arange(501) * 1e-3
    assert [live.at(x) for x in t.tolist()] == offline.plan(t, 1)[1]
