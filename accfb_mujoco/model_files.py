"""The shipped MJCF models, and what a ``--model`` value names: a shipped model's name or a file.

The models live in ``models/`` at the top of a checkout; the wheel carries every one of them inside
the package (``accfb_mujoco/models/``), so a name works from an installed wheel in any folder. A
bare name, with no folder and no suffix (``chain2``), names a shipped model; anything else
(``models/chain2.xml``, ``my_slider.xml``, ``./chain2``, a ``Path``) is a file path, taken as it is.

Run:  python -c "from accfb_mujoco.model_files import shipped_models; print(shipped_models())"

Examples
--------
>>> from accfb_mujoco.model_files import model_file, shipped_models
>>> sorted(shipped_models())[:2]
['chain2', 'chain3']
>>> model_file("chain2").endswith("chain2.xml")
True
>>> model_file("models/chain2.xml")
'models/chain2.xml'
"""

from __future__ import annotations

import functools
import os
from importlib import resources
from pathlib import Path

SUFFIX = ".xml"
DEFAULT = "slider"  # the model every command runs without --model


@functools.cache
def shipped_folder() -> Path:
    """The folder of the shipped models: inside the installed package, or ``models/`` of a checkout
    (found once per process: the package does not move while it runs)."""
    inside = resources.files("accfb_mujoco") / "models"
    if inside.is_dir():
        return Path(str(inside))
    return Path(__file__).resolve().parents[1] / "models"


def shipped_models() -> dict[str, Path]:
    """Every shipped model, by name (the file's stem): ``{"chain2": Path(...), ...}``, sorted by name."""
    return {p.stem: p for p in sorted(shipped_folder().glob(f"*{SUFFIX}"))}


def is_name(value: str | os.PathLike) -> bool:
    """Whether ``value`` is a bare model name (a string with no folder and no suffix); a ``Path`` is a path."""
    return (
        isinstance(value, str) and bool(value) and os.sep not in value and "/" not in value and not Path(value).suffix
    )


def model_file(value: str | os.PathLike) -> str:
    """The MJCF file that ``value`` names: a shipped model's file for a bare name, else ``value`` itself.

    Raises ``ValueError`` (one line, listing the shipped names) for a bare name that no shipped
    model has. A path is returned unchanged: whether it exists is the model loader's check.
    """
    if not is_name(value):
        return os.fsdecode(value)
    models, name = shipped_models(), value
    if name not in models:
        raise ValueError(
            f"no shipped model named {name!r}: the shipped models are {', '.join(models)}; "
            f"give a file path for another model (e.g. ./{name}{SUFFIX})"
        )
    return str(models[name])


def default_model_file() -> Path:
    """The shipped slider, the model of every command run without ``--model`` (``shipped_models()["slider"]``)."""
    return shipped_folder() / f"{DEFAULT}{SUFFIX}"
