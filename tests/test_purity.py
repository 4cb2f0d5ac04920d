"""The layers hold: what each subpackage may import, and where a ``main()`` may live.

* ``numerics`` imports numpy and the standard library only (neither MuJoCo, Rerun, Dask nor
  pyarrow, nor any other layer of the package);
* ``simulation`` imports neither Rerun nor Dask (nor ``recording``, ``sweeps`` or ``cli``);
* ``recording`` imports neither ``simulation``, ``sweeps`` nor ``cli`` (so not MuJoCo either);
* ``sweeps`` imports neither ``recording`` nor ``cli`` (so not Rerun either);
* only the modules of ``cli`` define ``main``.

Each rule is checked twice: in a fresh interpreter that imports every module of the folder and
lists what was loaded, and on the source of every module, so that an import inside a function
(loaded only when it runs) breaks the rule as well.
"""

from __future__ import annotations

import ast
import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest

import accfb_mujoco

PACKAGE = Path(accfb_mujoco.__file__).parent
LAYERS = ("numerics", "simulation", "recording", "sweeps", "cli")
THIRD_PARTY = ("mujoco", "rerun", "dask", "distributed", "pyarrow", "scipy", "pandas")

# Per folder: the third-party top-level packages and the package's own layers it must not import.
FORBIDDEN = {
    "numerics": (THIRD_PARTY, ("simulation", "recording", "sweeps", "cli")),
    "simulation": (("rerun", "dask", "distributed"), ("recording", "sweeps", "cli")),
    "recording": (("mujoco", "dask", "distributed"), ("simulation", "sweeps", "cli")),
    "sweeps": (("rerun",), ("recording", "cli")),
}


def modules_of(folder: str) -> list[str]:
    prefix = f"accfb_mujoco.{folder}"
    return [prefix] + [m.name for m in pkgutil.walk_packages([str(PACKAGE / folder)], prefix + ".")]


def imported_names(path: Path) -> set[str]:
    """Every module an ``import`` statement of the file names, anywhere in it, made absolute.

    A module's package is its folder, an ``__init__.py``'s is its own: the same list either way."""
    package = ["accfb_mujoco", *path.relative_to(PACKAGE).parent.parts]
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = package[: len(package) - node.level + 1] if node.level else []
            module = ".".join(base + ([node.module] if node.module else []))
            names.add(module)
            names.update(f"{module}.{alias.name}" for alias in node.names)  # `from .. import recording`
    return names


def breaks(name: str, folder: str) -> bool:
    third_party, layers = FORBIDDEN[folder]
    parts = name.split(".")
    if parts[0] == "accfb_mujoco":
        return len(parts) > 1 and parts[1] in layers
    return parts[0] in third_party


def test_the_rules_name_every_layer_and_every_module_is_checked():
    assert set(FORBIDDEN) | {"cli"} == set(LAYERS)
    folders = {p.parent.name for p in PACKAGE.glob("*/*.py")}
    assert folders == set(LAYERS)
    assert len(modules_of("numerics")) >= 20
    assert len(modules_of("recording")) >= 10


@pytest.mark.parametrize("folder", sorted(FORBIDDEN))
def test_a_fresh_interpreter_loads_nothing_a_layer_must_not_import(folder):
    code = (
        "import sys\n"
        + "".join(f"import {m}\n" for m in modules_of(folder))
        + "print('\\n'.join(sorted(sys.modules)))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    loaded = out.stdout.split()
    assert "numpy" in loaded
    assert [m for m in loaded if breaks(m, folder)] == []


@pytest.mark.parametrize("folder", sorted(FORBIDDEN))
def test_no_import_statement_of_a_layer_names_what_it_must_not_import(folder):
    bad = {
        f"{path.relative_to(PACKAGE)}: {name}"
        for path in sorted((PACKAGE / folder).rglob("*.py"))
        for name in imported_names(path)
        if breaks(name, folder)
    }
    assert sorted(bad) == []


def test_numerics_import_the_standard_library_and_numpy_only():
    allowed = set(sys.stdlib_module_names) | {"numpy", "accfb_mujoco"}
    bad = {
        f"{path.relative_to(PACKAGE)}: {name}"
        for path in sorted((PACKAGE / "numerics").rglob("*.py"))
        for name in imported_names(path)
        if name.split(".")[0] not in allowed
        or (name.startswith("accfb_mujoco.") and name.split(".")[1] not in ("numerics", "__version__"))
    }
    assert sorted(bad) == []


def test_the_package_root_imports_the_standard_library_numpy_and_the_numerics_only():
    """The public API at the root needs numpy only (its docstring says so); interrupts.py is stdlib only."""
    allowed = set(sys.stdlib_module_names) | {"numpy"}
    bad = {
        f"{path.name}: {name}"
        for path in sorted(PACKAGE.glob("*.py"))
        for name in imported_names(path)
        if name.split(".")[0] not in allowed | {"accfb_mujoco"}
        or (name.startswith("accfb_mujoco.") and name.split(".")[1] not in ("numerics", "interrupts"))
    }
    assert sorted(bad) == []
    assert {"__init__.py", "interrupts.py"} <= {p.name for p in PACKAGE.glob("*.py")}


def test_the_rules_catch_what_they_forbid():
    """The checks can fail: a lazy import of the recording in the sweeps, rerun in the numerics."""
    assert breaks("accfb_mujoco.recording.figure", "sweeps")
    assert breaks("rerun.blueprint", "simulation")
    assert breaks("mujoco", "numerics")
    assert not breaks("accfb_mujoco.numerics.noise", "recording")
    assert not breaks("pyarrow", "sweeps")
    path = PACKAGE / "recording" / "figure.py"
    names = imported_names(path)
    assert "accfb_mujoco.recording.writer" in names  # `from .writer import ...`, made absolute
    assert "accfb_mujoco.numerics.metrics" in names  # `from ..numerics.metrics import ...`


def test_only_the_commands_define_main():
    defined = sorted(
        str(path.relative_to(PACKAGE))
        for path in PACKAGE.rglob("*.py")
        if path.relative_to(PACKAGE).parts[0] != "cli"
        for node in ast.parse(path.read_text()).body
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef)
        and node.name == "main"
        or isinstance(node, ast.If)
        and "__main__" in ast.unparse(node.test)
    )
    assert defined == []
    assert any(
        isinstance(node, ast.FunctionDef) and node.name == "main"
        for node in ast.parse((PACKAGE / "cli" / "sim.py").read_text()).body
    )
