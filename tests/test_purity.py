"""The numerics import numpy only: neither MuJoCo nor Rerun is loaded by any module of the subpackage."""

import pkgutil
import subprocess
import sys

import accfb_mujoco.numerics


def test_numerics_load_neither_mujoco_nor_rerun():
    modules = [m.name for m in pkgutil.walk_packages(accfb_mujoco.numerics.__path__, "accfb_mujoco.numerics.")]
    assert len(modules) >= 8
    code = (
        "import sys\nimport accfb_mujoco\n"
        + "".join(f"import {m}\n" for m in modules)
        + "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('mujoco', 'rerun', 'pyarrow'))\n"
        + "print(','.join(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""
