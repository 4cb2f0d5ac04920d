"""The predicted standard deviations are calibrated: scripts/calibration.py's figures on a smaller batch.

300 seeded runs of the default slider at 25 dB (the script's table uses 1000). Each bound is about
3.5 to 5 standard errors of its figure at this run count, so a variance wrong by a factor of 1.5
(a standard deviation wrong by 22 %) fails them:

* ratio of empirical to predicted std: sampling sd 1/sqrt(2 R) = 4.1 %, bound 1 +- 0.15;
* fraction within +-2 sigma (95.45 % for a Gaussian): one instant's binomial sd
  sqrt(0.0455 * 0.9545 / R) = 1.2 %, bound +- 3.5 % (the mean over instants varies less);
* mean NEES of (x, xdot) (2 when calibrated): one instant's sd 2/sqrt(R) = 0.115, bound +- 0.35.
"""

import importlib.util
from pathlib import Path

import pytest

RUNS = 300


@pytest.fixture(scope="module")
def figures():
    path = Path(__file__).resolve().parents[1] / "scripts" / "calibration.py"
    spec = importlib.util.spec_from_file_location("calibration", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.calibrate(RUNS, seed=7)


@pytest.mark.parametrize("name", ["paper", "integral", "integral-bias"])
def test_the_predicted_std_is_calibrated(figures, name):
    rows = figures[name]
    for field, r in rows.items():
        if field == "nees":
            assert abs(r["mean"] - 2.0) <= 0.35, (name, r)
            continue
        for ratio in r["ratio"]:
            assert abs(ratio - 1.0) <= 0.15, (name, field, r["ratio"])
        assert abs(r["coverage"] - 0.9545) <= 0.035, (name, field, r["coverage"])
        assert abs(r["coverage_estimated"] - 0.9545) <= 0.035, (name, field, r["coverage_estimated"])
