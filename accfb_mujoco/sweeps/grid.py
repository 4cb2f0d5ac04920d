"""The grid of a sweep: ``FIELD=V1,V2,...`` axes over :class:`Scenario` fields and the model, and their settings.

Every field of :class:`~accfb_mujoco.simulation.scenario.Scenario` can be an axis, and so can
``model`` (a shipped model's name or an MJCF file). Values are parsed by the field's type (a finite number, a whole
number, a name among the allowed ones, ``true``/``false``, ``none`` where the field may be unset,
``a:b:c`` for the three poles), then every setting of the product is made a Scenario and
checked against its model, as a single run's options are. A value refused in every setting that
holds it is a bad value: one line each, and nothing runs. A setting refused although each of
its values works elsewhere (``eps=0.3`` with ``t_max=0.25``) is reported in one line and skipped.

A chain model's settings are those of ``accfb-mc --model``: only the fields of
:data:`~accfb_mujoco.sweeps.tasks.CHAIN_FIELDS` may be swept (any other axis is refused in one
line), eps and t_max are chosen by conditioning for each setting (:func:`~.tasks.chain_scenario`).
A grid over models of both kinds is refused in one line: their settings and figures differ.
"""

from __future__ import annotations

import itertools
import math
import os
import typing
from dataclasses import dataclass

from ..model_files import model_file
from ..numerics.controller import LAWS
from ..numerics.equations import EQUATION_SETS
from ..numerics.general_slider import GENERAL
from ..numerics.quadrature import QUADRATURES
from ..numerics.reference import REFERENCES
from ..simulation.plant import ModelError, PlantParams, load_plant
from ..simulation.scenario import Scenario, SettingError, check_scenario, setting_hints
from .tasks import CHAIN_FIELDS, chain_scenario, model_kind, runner_for

MODEL = "model"  # the axis over models (names or MJCF files); every other axis is a Scenario field
MAX_SETTINGS = 100_000  # settings in one sweep: each is a row group of the results and a point of the plots
MAX_VALUES = 10_000  # values on one axis
UNITS = {
    "duration": "s",
    "control_period": "s",
    "eps": "s",
    "t_max": "s",
    "noise_snr_db": "dB",
    "noise_std": "m/s^2",
    "accel_bias": "m/s^2",
    "drop_rate": "",
    "x0": "m",
    "xdot0": "m/s",
    "poles": "1/s",
    "prior_mass": "kg",
    "prior_damping": "N*s/m",
    "prior_stiffness": "N/m",
    "windows": "",
    "seed": "",
    "probe_rms": "m",
    "probe_min_hz": "Hz",
    "probe_max_hz": "Hz",
}
CHOICES = {"equations": (*EQUATION_SETS, GENERAL), "quadrature": QUADRATURES, "law": LAWS, "reference": REFERENCES}
TRUE, FALSE = ("true", "yes", "1"), ("false", "no", "0")


class GridError(ValueError):
    """Bad grid input: one message line per bad value (``lines``)."""

    def __init__(self, lines: list[str]) -> None:
        super().__init__("\n".join(lines))
        self.lines = lines


def _kinds() -> dict[str, str]:
    kinds = {}
    for name, hint in setting_hints().items():  # the flat settings: the estimator's among them
        args = typing.get_args(hint)
        if hint is bool:
            kinds[name] = "bool"
        elif hint is int:
            kinds[name] = "int"
        elif hint is float:
            kinds[name] = "float"
        elif hint is str:
            kinds[name] = "str"
        elif float in args and type(None) in args:
            kinds[name] = "float or none"
        elif typing.get_origin(hint) is tuple:
            kinds[name] = "poles"
        else:  # a new Scenario field of another type must be taught here
            raise TypeError(f"Scenario.{name}: no grid parser for {hint}")
    kinds[MODEL] = "model"
    return kinds


KINDS = _kinds()  # field -> how its values are written
NUMERIC = {"float", "float or none", "int"}  # fields plotted on a numeric axis; the others are categories


def _number(field: str, text: str) -> float:
    unit = f" in {UNITS[field]}" if UNITS.get(field) else ""
    try:
        if "_" in text or not text.isascii():  # float() reads "1_0" as 10 and "２" as 2
            raise ValueError
        value = float(text)
    except ValueError:
        raise ValueError(f"{field} must be a number{unit} in digits 0-9, got {text!r}") from None
    if not math.isfinite(value):
        raise ValueError(f"{field} must be finite, got {text!r}")
    return value


def parse_value(field: str, text: str):
    """One value of an axis, typed as the Scenario field (ValueError naming the field if it cannot be)."""
    kind = KINDS[field]
    text = text.strip()
    if kind == "float":
        return _number(field, text)
    if kind == "float or none":
        return None if text.lower() == "none" else _number(field, text)
    if kind == "int":
        try:
            if "_" in text or not text.isascii():  # int() reads "1_0" as 10 and "２" as 2
                raise ValueError
            return int(text)
        except ValueError:
            raise ValueError(f"{field} must be a whole number in digits 0-9, got {text!r}") from None
    if kind == "bool":
        if text.lower() in TRUE:
            return True
        if text.lower() in FALSE:
            return False
        raise ValueError(f"{field} must be true or false, got {text!r}")
    if kind == "poles":
        parts = text.split(":")
        if len(parts) != 3:
            raise ValueError(f"poles must be three numbers in 1/s written a:b:c (e.g. -5:-5:-5), got {text!r}")
        return tuple(_number("poles", p) for p in parts)
    if kind == "str" and field in CHOICES and text not in CHOICES[field]:
        raise ValueError(f"{field} must be one of {', '.join(CHOICES[field])}, got {text!r}")
    if not text:
        raise ValueError(f"{field} needs a value, got an empty one")
    return text


def format_value(field: str, value) -> str:
    """A value as the grid writes it (numbers with %g, None as none, poles a:b:c)."""
    if value is None:
        return "none"
    if KINDS[field] == "poles":
        return ":".join(f"{p:g}" for p in value)
    if KINDS[field] == "bool":
        return "true" if value else "false"
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


@dataclass(frozen=True)
class Axis:
    """One swept field and its values, in the order typed."""

    field: str
    values: tuple
    option: str = "--grid"  # where the command took it from, for its messages (--snr, --equations)

    @property
    def numeric(self) -> bool:
        return KINDS[self.field] in NUMERIC

    def where(self, value) -> str:
        """How the command's input wrote ``value``: ``--grid eps=0.02``, ``--snr 20``."""
        shown = format_value(self.field, value)
        return f"--grid {self.field}={shown}" if self.option == "--grid" else f"{self.option} {shown}"


def read_axis(text: str) -> tuple[Axis | None, list[str]]:
    """``FIELD=V1,V2,...`` as an :class:`Axis` of its good values, and one line per bad value."""
    where = f"--grid {text}" if len(text) <= 60 else f"--grid {text[:40]}…"
    field, sep, values = text.partition("=")
    field = field.strip()
    if not sep or not field:
        return None, [f"{where}: an axis is FIELD=V1,V2,... (e.g. eps=0.02,0.05)"]
    if field not in KINDS:
        return None, [f"--grid {field}: no such field; the fields are {', '.join(sorted(KINDS))}"]
    texts = values.split(",")
    if len(texts) > MAX_VALUES:
        return None, [f"--grid {field}: {len(texts):,} values, at most {MAX_VALUES:,} on one axis"]
    lines, typed = [], []
    for t in texts:
        try:
            typed.append(parse_value(field, t))
        except ValueError as exc:
            lines.append(f"--grid {field}={t.strip()}: {exc}")
    twice = sorted({format_value(field, v) for v in typed if typed.count(v) > 1})
    if twice:
        lines.append(f"--grid {field} lists {', '.join(twice)} more than once: each value once")
        typed = list(dict.fromkeys(typed))
    return (Axis(field, tuple(typed)) if typed else None), lines


def read_grid(texts: list[str]) -> tuple[list[Axis], list[str]]:
    """Every axis of ``--grid`` with its good values, and one line per bad value of any axis."""
    axes, lines = [], []
    for text in texts:
        axis, bad = read_axis(text)
        lines += bad
        if axis is not None:
            axes.append(axis)
    fields = [a.field for a in axes]
    for f in sorted({f for f in fields if fields.count(f) > 1}):
        lines.append(f"--grid {f} is given more than once: one axis per field")
    return [a for i, a in enumerate(axes) if a.field not in fields[:i]], lines


def parse_grid(texts: list[str]) -> list[Axis]:
    """Every axis of ``--grid``; :class:`GridError` with one line per bad value of any axis."""
    axes, lines = read_grid(texts)
    if lines:
        raise GridError(lines)
    return axes


@dataclass(frozen=True)
class Setting:
    """A point of the grid: its position, its swept values (axis order), its scenario and model (absolute path)."""

    index: int
    values: tuple
    scenario: Scenario
    model: str | None

    def label(self, axes: list[Axis]) -> str:
        return " ".join(f"{a.field}={format_value(a.field, v)}" for a, v in zip(axes, self.values, strict=True))


def check_model(path: str | None, option: str) -> PlantParams:
    """Load a model for a sweep: a slider, or a kind with a batched runner; its parameters, or ValueError."""
    try:
        kind = model_kind(path)
        runner_for(kind, path)
        return load_plant(path).params
    except ModelError as exc:
        text = str(exc)
        text = text[len(str(path)) + 2 :] if path is not None and text.startswith(f"{path}: ") else text
        raise ValueError(f"{option}: {text}") from None


def expand(
    axes: list[Axis], base: dict, model: str | None, options: dict[str, str] | None = None
) -> tuple[list[Setting], list[tuple[Setting, str]]]:
    """The settings of the grid's product (first axis slowest), and those refused with their reason.

    ``base`` holds the Scenario fields of the settings that are not swept; ``model`` the MJCF file
    when ``model`` is not swept; ``options`` names the command's option of each base field, for
    its messages. Raises :class:`GridError` for bad values (see the module docstring).
    """
    count = math.prod(len(a.values) for a in axes)
    if count > MAX_SETTINGS:
        raise GridError([f"--grid: {count:,} settings, at most {MAX_SETTINGS:,} in one sweep"])
    params: dict = {}
    lines = []
    models = next((a.values for a in axes if a.field == MODEL), (model,))
    files = {None: None}  # each model as typed (a shipped model's name or a path) -> its file
    for m in models:
        option = f"--grid model={m}" if any(a.field == MODEL for a in axes) else "--model"
        try:
            files[m] = None if m is None else model_file(m)
        except ValueError as exc:  # a name no shipped model has
            lines.append(f"{option}: {exc}")
            continue
        try:
            params[files[m]] = check_model(files[m], option)
        except ValueError as exc:
            lines.append(str(exc))
    if lines:
        raise GridError(lines)
    kinds = {model_kind(f) for f in params}
    if len(kinds) > 1:
        raise GridError(
            ["--grid model: slider and chain models in one grid: their settings and figures differ, sweep each alone"]
        )
    chain = kinds == {"chain"}
    if chain:
        lines = [
            f"{a.where(a.values[0]).split('=')[0]}: a chain model's settings sweep only "
            f"{', '.join(CHAIN_FIELDS)} (eps and t_max are chosen by conditioning, as accfb-mc --model does)"
            for a in axes
            if a.field != MODEL and a.field not in CHAIN_FIELDS
        ]
        if lines:
            raise GridError(lines)
    good, refused = [], []
    for index, values in enumerate(itertools.product(*(a.values for a in axes))):
        fields = dict(base)
        m = files.get(model, model)
        for a, v in zip(axes, values, strict=True):
            if a.field == MODEL:
                m = files[v]
            else:
                fields[a.field] = v
        try:
            sc = Scenario(**fields)
            if chain:
                sc = chain_scenario(sc, m)  # eps, t_max and windows chosen by conditioning
            else:
                check_scenario(sc, params[m])
        except ValueError as exc:  # SettingError and the checks' own ValueErrors
            field = exc.field if isinstance(exc, SettingError) else None
            refused.append((Setting(index, values, None, m), field, str(exc)))
            continue
        good.append(Setting(index, values, sc, None if m is None else os.path.abspath(m)))  # workers elsewhere
    alone = {} if chain else _alone(axes, base, model, params)
    lines = _bad_values(axes, good, refused, options or {}, alone)
    if lines:
        raise GridError(lines)
    return good, [(s, msg) for s, _, msg in refused]


def _alone(axes: list[Axis], base: dict, model, params: dict) -> dict[tuple[int, object], str]:
    """The values refused for their own field in the base setting with only them changed (``eps=-1``)."""
    bad = {}
    for i, a in enumerate(axes):
        if a.field == MODEL:
            continue
        for v in a.values:
            try:
                check_scenario(
                    Scenario(**(base | {a.field: v})), params[model] if model in params else next(iter(params.values()))
                )
            except SettingError as exc:
                if exc.field == a.field:
                    bad[i, v] = str(exc)
            except ValueError:
                pass
    return bad


def _bad_values(
    axes: list[Axis], good: list[Setting], refused: list, options: dict[str, str], alone: dict
) -> list[str]:
    """One line per value that no setting accepts (see the module docstring), or per base option none does.

    Bad first: a value refused for its own field in the base setting with only it changed
    (``eps=-1``), or whose every setting is refused, one of them for its own field
    (``drop_rate=2``). Then, among the settings free of those, a value none of them accepts
    (``eps=0.2`` when every t_max is too short for it). A setting refused only because it holds
    another bad value does not count against its other values.
    """
    if not refused and not alone:
        return []
    swept = {a.field for a in axes}
    if not good:
        fields = {f for _, f, _ in refused}
        if len(fields) == 1 and next(iter(fields)) not in swept and next(iter(fields)) is not None:
            _, field, msg = refused[0]  # the base option is wrong whatever the grid
            return [f"{options.get(field, field)}: {msg}"]
    ok = [{s.values[i] for s in good} for i in range(len(axes))]
    bad = {key: msg for key, msg in alone.items() if key[1] not in ok[key[0]]}
    for i, a in enumerate(axes):  # first: refused everywhere, at least once for the value's own field
        for v in a.values:
            mine = [(f, m) for s, f, m in refused if s.values[i] == v]
            if v not in ok[i] and (i, v) not in bad and any(f == a.field for f, _ in mine):
                bad[i, v] = next(m for f, m in mine if f == a.field)
    rest = [(s, m) for s, _, m in refused if not any((i, v) in bad for i, v in enumerate(s.values))]
    for i, a in enumerate(axes):  # then: among the settings free of those, refused everywhere
        for v in a.values:
            if v in ok[i] or (i, v) in bad:
                continue
            mine = [m for s, m in rest if s.values[i] == v]
            if mine:
                bad[i, v] = mine[0]
    return [f"{a.where(v)}: {bad[i, v]}" for i, a in enumerate(axes) for v in a.values if (i, v) in bad]
