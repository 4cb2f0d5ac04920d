"""The public API: root exports, and ``estimate()`` on data simulated outside the project."""

import subprocess
import sys

import numpy as np
import pytest
from analytic import expm

import accfb_mujoco
from accfb_mujoco import INTEGRAL_BIAS, AlgebraicEstimator, EstimatorConfig, estimate

# Two plants other than the shipped one: (m kg, c N*s/m, k N/m), one underdamped, one overdamped.
PLANTS = {"underdamped": (0.7, 0.9, 6.0), "overdamped": (2.5, 9.0, 3.0)}
EXACT = 1e-9  # the claim: noise-free error at most 1e-9 with exact-ZOH weights on irregular grids


def zoh_log(m, c, k, t, force, x0, xdot0, bias=0.0):
    """Exact samples of m xddot + c xdot + k x = u under a zero-order hold, independent of the package.

    ``force[j]`` acts on [t_j, t_(j+1)). Returns (acceleration read at each t_j, which is under
    force[j - 1], and zero force at t_0; truth [int x, x, xdot] at each t_j).
    """
    A = np.array([[0, 1, 0, 0], [0, 0, 1, 0], [0, -k / m, -c / m, 1 / m], [0, 0, 0, 0]], dtype=float)
    s = np.array([0.0, x0, xdot0, 0.0])
    truth = np.empty((t.size, 3))
    truth[0] = s[:3]
    for j in range(t.size - 1):
        s[3] = force[j]
        s = expm(A * (t[j + 1] - t[j])) @ s
        truth[j + 1] = s[:3]
    held = np.concatenate([[0.0], force[:-1]])
    acceleration = (held - c * truth[:, 2] - k * truth[:, 1]) / m + bias
    return acceleration, truth


def jittered_times(n, seed, mean=1e-3, jitter=0.2):
    """n increasing times from 0, steps uniform in mean * [1 - jitter, 1 + jitter]."""
    steps = mean * (1.0 + np.random.default_rng(seed).uniform(-jitter, jitter, n - 1))
    return np.concatenate([[0.0], np.cumsum(steps)])


def force_of(t, phase):
    return 0.8 + 1.5 * np.sin(2 * np.pi * 1.7 * t + phase) + 0.6 * (t > 0.21)


def _errors(result, truth, x0, xdot0):
    ok = result.valid
    return {
        "x_int": np.abs(result.x_int - truth[..., 0])[ok].max(),
        "x": np.abs(result.x - truth[..., 1])[ok].max(),
        "xdot": np.abs(result.xdot - truth[..., 2])[ok].max(),
        "x0": np.abs(result.x0 - x0)[ok].max(),
        "xdot0": np.abs(result.xdot0 - xdot0)[ok].max(),
    }


def test_root_exports_the_api():
    names = {
        "AlgebraicEstimator",
        "EstimatorConfig",
        "Estimate",
        "PAPER",
        "INTEGRAL",
        "INTEGRAL_BIAS",
        "EQUATION_SETS",
        "PidController",
        "PidGains",
        "estimate",
    }
    assert names <= set(accfb_mujoco.__all__)
    for name in accfb_mujoco.__all__:
        assert getattr(accfb_mujoco, name) is not None
    assert set(accfb_mujoco.EQUATION_SETS.values()) == {accfb_mujoco.PAPER, accfb_mujoco.INTEGRAL, INTEGRAL_BIAS}


def test_root_import_loads_neither_mujoco_nor_rerun():
    code = "import sys, accfb_mujoco; print(sorted(m for m in sys.modules if m.split('.')[0] in ('mujoco', 'rerun')))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


@pytest.mark.parametrize(
    "plant, preset",
    [("underdamped", "recommended"), ("underdamped", "paper"), ("overdamped", "recommended")],
)
def test_irregular_zoh_data_are_estimated_exactly(plant, preset):
    """+-20 % jitter around 1 kHz, two runs on one clock, past a window restart: error <= 1e-9."""
    m, c, k = PLANTS[plant]
    # t_max shortened from the preset's so that 0.3 s of data cover a restart of every window
    config = getattr(EstimatorConfig, preset)(t_max=0.2)
    assert config.quadrature == "exact-zoh"
    t = jittered_times(300, seed=7)
    states = [(0.1, -0.4), (-0.25, 0.3)]
    logs = [zoh_log(m, c, k, t, force_of(t, phase), *s) for phase, s in zip((0.0, 1.0), states, strict=True)]
    acceleration = np.stack([a for a, _ in logs])
    force = np.stack([force_of(t, phase) for phase in (0.0, 1.0)])
    result = estimate(t, acceleration, force, mass=m, damping=c, stiffness=k, config=config)
    truth = np.stack([tr for _, tr in logs])
    x0, xdot0 = np.array(states).T[:, :, None]
    errors = _errors(result, truth, x0, xdot0)
    # estimates from eps on; the paper's single window is blind again for eps after its restart
    expected = (t >= config.eps) if config.windows > 1 else (t % config.t_max >= config.eps)
    assert (result.valid == expected).sum() >= t.size - 2 and result.valid.sum() > 0.5 * result.valid.size
    assert max(errors.values()) <= EXACT, errors


def test_irregular_zoh_data_with_a_bias_are_estimated_exactly():
    # measured: 2.6e-11 m here; on the overdamped plant 2.1e-9 m just after eps, and 1.5e-9 m on a
    # uniform grid too: rounding in the bias set's P(t) (det = -b^3 t^9 / 30), not the grid
    m, c, k = PLANTS["underdamped"]
    config = EstimatorConfig.recommended(equations=INTEGRAL_BIAS, t_max=0.2)
    t = jittered_times(300, seed=8)
    force = force_of(t, 0.5)
    bias = 0.15
    acceleration, truth = zoh_log(m, c, k, t, force, 0.1, -0.4, bias=bias)
    result = estimate(t, acceleration, force, mass=m, damping=c, stiffness=k, config=config)
    errors = _errors(result, truth, 0.1, -0.4)
    errors["bias"] = np.abs(result.bias - bias)[result.valid].max()
    assert max(errors.values()) <= EXACT, errors
    assert list(result.columns()) == ["t", "x_int", "x", "xdot", "x0", "xdot0", "bias"] + [
        "x_int_std",
        "x_std",
        "xdot_std",
        "x0_std",
        "xdot0_std",
        "bias_std",
        "cov_x_xdot",
    ]


def test_pairing_each_sample_with_its_own_rows_force_costs_accuracy():
    """The convention is the one implemented: shifting the force by one row breaks exactness."""
    m, c, k = PLANTS["underdamped"]
    t = np.arange(600) * 1e-3
    force = force_of(t, 0.0)
    acceleration, truth = zoh_log(m, c, k, t, force, 0.1, -0.4)
    right = estimate(t, acceleration, force, mass=m, damping=c, stiffness=k)
    # rows shifted: the acceleration of row k paired with the force that starts at t_k
    wrong = estimate(t, acceleration, np.concatenate([force[1:], force[-1:]]), mass=m, damping=c, stiffness=k)
    e_right = np.abs(right.x - truth[:, 1])[right.valid].max()
    e_wrong = np.abs(wrong.x - truth[:, 1])[wrong.valid].max()
    assert e_right <= 1e-13
    assert e_wrong > 1e3 * e_right and e_wrong > 1e-6


def test_no_estimate_before_eps_and_one_at_every_sample_after():
    m, c, k = PLANTS["underdamped"]
    config = EstimatorConfig.recommended()
    t = np.arange(300) * 1e-3
    result = estimate(t, np.zeros_like(t), np.zeros_like(t), mass=m, damping=c, stiffness=k)
    before = t < config.eps - 1e-9
    for name in ("x_int", "x", "xdot", "x0", "xdot0"):
        a = result[name]
        assert np.isnan(a[before]).all() and np.isfinite(a[~before]).all()
        assert not a.flags.writeable
    assert result.bias is None


def test_many_runs_equal_single_runs_bit_for_bit():
    m, c, k = PLANTS["overdamped"]
    t = np.arange(200) * 1e-3
    forces = np.stack([force_of(t, p) for p in (0.0, 2.0, 4.0)])
    accs = np.stack([zoh_log(m, c, k, t, f, 0.05 * j, -0.1 * j)[0] for j, f in enumerate(forces)])
    batch = estimate(t, accs, forces, mass=m, damping=c, stiffness=k)
    for j in range(3):
        single = estimate(t, accs[j], forces[j], mass=m, damping=c, stiffness=k)
        for name in ("x_int", "x", "xdot", "x0", "xdot0"):
            assert np.array_equal(batch[name][j], single[name], equal_nan=True)
    # a clock per run: each run estimated on its own clock gives the same as alone
    clocks = np.stack([t, 2 * t])
    two = estimate(clocks, accs[:2], forces[:2], mass=m, damping=c, stiffness=k)
    alone = estimate(2 * t, accs[1], forces[1], mass=m, damping=c, stiffness=k)
    assert np.array_equal(two.x[1], alone.x, equal_nan=True)


def test_constructor_from_physical_parameters_is_the_normalised_one():
    m, c, k = PLANTS["underdamped"]
    est = AlgebraicEstimator.from_physical(m, c, k)
    assert (est.a, est.b) == (-c / m, -k / m)
    assert est.config == EstimatorConfig.recommended()


def test_a_dropped_sample_is_predicted():
    m, c, k = PLANTS["underdamped"]
    t = np.arange(300) * 1e-3
    force = force_of(t, 0.0)
    acceleration, truth = zoh_log(m, c, k, t, force, 0.1, -0.4)
    acceleration[[3, 120, 121]] = np.nan
    result = estimate(t, acceleration, force, mass=m, damping=c, stiffness=k)
    assert np.flatnonzero(result.dropped).tolist() == [3, 120, 121]
    assert np.abs(result.x - truth[:, 1])[result.valid].max() <= 1e-13


GOOD = np.arange(5) * 1e-3


@pytest.mark.parametrize(
    "t, acceleration, force, message",
    [
        (GOOD, np.zeros(4), np.zeros(5), "shapes"),
        (GOOD[:1], np.zeros(1), np.zeros(1), "at least 2 samples"),
        (np.array([0, 1e-3, 1e-3, 3e-3, 4e-3]), np.zeros(5), np.zeros(5), r"t\[2\]: time must increase"),
        (np.array([0, 1e-3, np.nan, 3e-3, 4e-3]), np.zeros(5), np.zeros(5), r"t\[2\]: time must be finite"),
        (GOOD, np.zeros((2, 5)), np.where(np.arange(10).reshape(2, 5) == 8, np.inf, 0.0), r"force\[1, 3\]"),
        (GOOD, np.zeros(5), np.array([0, 0, np.nan, 0, 0]), r"force\[2\]: the force must be finite"),
        (GOOD, np.array([0, 0, np.inf, 0, 0]), np.zeros(5), r"acceleration\[2\]: acceleration must be finite or NaN"),
        (GOOD, np.array([np.nan, 0, 0, 0, 0]), np.zeros(5), r"acceleration\[0\]: the first sample must be read"),
        (np.zeros((2, 2, 5)), np.zeros(5), np.zeros(5), r"shape \(n_samples,\) or \(n_runs, n_samples\)"),
    ],
)
def test_bad_arrays_are_refused_naming_the_entry(t, acceleration, force, message):
    with pytest.raises(ValueError, match=message):
        estimate(t, acceleration, force, mass=1.0, damping=0.5, stiffness=3.0)


@pytest.mark.parametrize(
    "plant, message",
    [((0.0, 1.0, 1.0), "mass"), ((1.0, np.nan, 1.0), "damping"), ((1.0, 1.0, 0.0), "unobservable")],
)
def test_bad_plants_are_refused(plant, message):
    m, c, k = plant
    with pytest.raises(ValueError, match=message):
        estimate(GOOD, np.zeros(5), np.zeros(5), mass=m, damping=c, stiffness=k)


def test_docs_equations_names_code_that_exists_and_no_outside_document():
    """docs/equations.md maps equations to code: every function it names must exist."""
    import importlib
    import re
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    text = (root / "docs" / "equations.md").read_text()
    # the names of the documents that do not ship, spelled so that this file does not cite them either
    for outside in ("SPEC" + ".md", "API" + "-NOTES", ".." + "/shared", "STYLE" + ".md"):
        assert outside not in text
    names = {
        "equations": [
            "_paper_matrix",
            "_paper_rhs",
            "_integral_matrix",
            "_integral_rhs",
            "_bias_matrix",
            "_bias_rhs",
            "PAPER",
            "INTEGRAL",
            "INTEGRAL_BIAS",
        ],
        "quadrature": ["Trapezoid", "ExactZoh", "shift", "zoh_step"],
        "estimator": ["AlgebraicEstimator", "EstimatorConfig"],
        "api": ["estimate"],
        "controller": ["PidController", "PidGains"],
        "statespace": ["zoh", "check_observability"],
        "general_estimator": ["recommended_config", "choose_config"],
    }
    for module, attributes in names.items():
        mod = importlib.import_module(f"accfb_mujoco.numerics.{module}")
        for name in attributes:
            assert f"`{name}" in text or f".{name}`" in text or f"{name}(" in text, name
            assert hasattr(mod, name), f"{module}.{name}"
    for path, test in re.findall(r"`(tests/test_\w+\.py)(?:::(\w+))?`", text):
        assert (root / path).is_file(), path
        if test:
            assert f"def {test}(" in (root / path).read_text(), test
