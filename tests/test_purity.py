"""The numerics import numpy only: neither MuJoCo nor Rerun is loaded by them."""

import subprocess
import sys

PURE = [
    "equations",
    "quadrature",
    "estimator",
    "controller",
    "reference",
    "noise",
    "metrics",
    "montecarlo",
    "baselines",
]


def test_numerics_load_neither_mujoco_nor_rerun():
    code = (
        "import sys\n"
        + "".join(f"import accfb_mujoco.{m}\n" for m in PURE)
        + "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('mujoco', 'rerun', 'pyarrow'))\n"
        + "print(','.join(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""
