"""The predicted standard deviations are calibrated: scripts/calibration.py's figures on smaller batches.

300 seeded runs of each one-cart plant at 25 dB (the default slider, the soft and the stiff one),
200 of chain2 (the page's tables use 1000). Each bound is a fixed number of standard errors of its
figure at the run count R, so a variance wrong by a factor of 1.5 (a standard deviation wrong by
22 %, 5.4 standard errors of a ratio at R = 300) fails them (test_a_wrong_sigma_fails_the_bounds):

* ratio of empirical to predicted std: (R - 1) ratio^2 is chi2(R - 1), sd 1/sqrt(2 (R - 1)) (4.1 % at
  R = 300, 5.0 % at 200), bound 3.7 sd: 1 +- 0.151, 1 +- 0.185 (64 to 84 ratios per plant, each outside
  by chance with p = 2e-4);
* fraction within +-2 sigma over every (run, instant) pair from eps (95.45 % for a Gaussian), sigma
  given and estimated: bound 2.9 binomial sd of one instant, sqrt(0.0455 * 0.9545 / R): +- 3.5 %,
  +- 4.3 % (the mean over the instants varies less: within 94.1-96.4 % over 10 seeds at 1000 runs);
* mean over the instants of the NEES of (x, xdot), per cart (2 when calibrated): bound 3 sd of one
  instant's, 2/sqrt(R): +- 0.35, +- 0.42.
"""

import dataclasses
import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

RUNS = {"slider": 300, "soft": 300, "stiff": 300, "chain2": 200}  # chain2: 4 s of two carts, twice the cost a run


def ratio_bound(runs):
    """3.7 sd of a calibrated ratio of stds: (R - 1) ratio^2 is chi2(R - 1), sd 1 / sqrt(2 (R - 1))."""
    return 3.7 / np.sqrt(2 * (runs - 1))


def coverage_bound(runs):
    """2.9 binomial sd of one instant's fraction within +-2 sigma (the fraction over every pair varies less)."""
    return 2.9 * np.sqrt(0.0455 * 0.9545 / runs)


def nees_bound(runs):
    """3 sd of one instant's mean NEES of (x, xdot) over R runs, 2 / sqrt(R) (the mean over instants varies less)."""
    return 3 * 2 / np.sqrt(runs)


ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "calibration.md"


@pytest.fixture(scope="module")
def calibration():
    path = ROOT / "scripts" / "calibration.py"
    spec = importlib.util.spec_from_file_location("calibration", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("calibration", module)  # its dataclass looks its module up
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module", params=["slider", "soft", "stiff", "chain2"])
def figures(request, calibration):
    runs = RUNS[request.param]
    return request.param, calibration.calibrate_plant(calibration.make_plant(request.param), runs, seed=7)


def test_the_predicted_std_is_calibrated(figures):
    plant, res = figures
    runs = res["runs"]
    assert runs == RUNS[plant]
    sets = [k for k in res if k not in ("sigma", "runs")]
    assert sets == (["general", "general-bias"] if plant == "chain2" else ["paper", "integral", "integral-bias"])
    for name in sets:
        rows = {f: r for f, r in res[name].items() if f not in ("nees", "times", "eps")}
        fields = 5 + ("bias" in name)
        assert len(rows) == (2 * fields - ("bias" in name) if plant == "chain2" else fields), rows.keys()
        for field, r in rows.items():
            assert len(r["ratio"]) == 4 and np.all(np.isfinite(r["ratio"])), (plant, name, field)
            for ratio in r["ratio"]:
                assert abs(ratio - 1.0) <= ratio_bound(runs), (plant, name, field, r["ratio"])
            assert abs(r["coverage"] - 0.9545) <= coverage_bound(runs), (plant, name, field, r["coverage"])
            assert abs(r["coverage_estimated"] - 0.9545) <= coverage_bound(runs), (
                plant,
                name,
                field,
                r["coverage_estimated"],
            )
        for n in res[name]["nees"]:
            assert abs(n["mean"] - 2.0) <= nees_bound(runs), (plant, name, n)


def test_the_ratio_instants_follow_eps(calibration):
    """Every ratio instant has an estimate: the sliders' 0.1-2 s after eps = 0.05 s, chain2's after its own eps."""
    for name in ("slider", "chain2"):
        plant = calibration.make_plant(name)
        for cfg, times in plant.sets.values():
            assert min(times) > cfg.eps and max(times) <= plant.t[-1] + 1e-9, (name, cfg, times)


def test_a_wrong_sigma_fails_the_bounds(calibration):
    """The bounds can fail: the slider's runs with noise 22 % above the sigma the std is predicted from."""
    slider = calibration.make_plant("slider")
    plant = dataclasses.replace(slider, noise_scale=1.22, sets={"paper": slider.sets["paper"]})  # one set shows it
    runs = RUNS["slider"]
    res = calibration.calibrate_plant(plant, runs, seed=3)["paper"]
    rows = [r for f, r in res.items() if f not in ("nees", "times", "eps")]
    assert np.median([r["ratio"] for r in rows]) > 1 + ratio_bound(runs)
    assert res["nees"][0]["mean"] > 2 + nees_bound(runs)
    assert max(r["coverage"] for r in rows) < 0.9545 - coverage_bound(runs)
    assert min(r["coverage_estimated"] for r in rows) > 0.9545 - coverage_bound(runs)  # sigma_hat sees the noise


def test_the_std_for_sigma_given_is_estimates(calibration):
    """given_sigma rescales the estimated-sigma std to sigma: estimate(..., noise_std=sigma)'s to rounding."""
    from accfb_mujoco import estimate

    for name in ("slider", "chain2"):
        plant = calibration.make_plant(name)
        cfg = list(plant.sets.values())[-1][0]  # with a bias: bias_std too
        sigma = calibration.sigma_for_snr(plant.acc, calibration.SNR_DB)
        y = plant.acc + sigma * np.random.default_rng(5).standard_normal((3, *plant.acc.shape))
        force = np.broadcast_to(plant.force, (3, plant.t.size))
        found = estimate(plant.t, y, force, config=cfg, **plant.kwargs)
        direct = estimate(plant.t, y, force, config=cfg, noise_std=sigma, **plant.kwargs)
        for field, std in calibration.given_sigma(found, sigma).items():
            want = direct[field]
            assert np.array_equal(np.isnan(std), np.isnan(want)), (name, field)
            ok = np.isfinite(want)
            assert np.allclose(std[ok], want[ok], rtol=1e-12, atol=0.0), (name, field)


def test_the_page_holds_a_table_per_plant(calibration):
    """docs/calibration.md holds the four tables between the script's markers (``--check`` rewrites nothing)."""
    text = PAGE.read_text(encoding="utf-8")
    names = [m.group("name") for m in calibration.MARK.finditer(text)]
    assert names == list(calibration.PLANTS)
    fresh = {name: "changed\n" for name in names[:1]}
    new, changed = calibration.page_tables(PAGE, fresh)
    assert changed == names[:1] and "changed\n<!-- /calibration -->" in new
