"""Settings declared once: a field of a settings dataclass carries its doc, unit, valid range
and flag name, and everything else comes from that declaration (the CleanRL ``Args`` habit,
like ``trainer/hyper.py``): the argparse flag and its ``--help`` text (:func:`add_flags`), the
check of a value whether it came from a flag or from code (:func:`validate`, called in the
dataclass's ``__post_init__``), the dataclass built from parsed flags (:func:`from_args`) and
the flags table of the docs (:func:`flags_table`).

    @dataclass(frozen=True)
    class Knobs:
        speed: float = speed_setting(10.0)
        seed: int = setting(0, "seed of the mission", low=0, high=2**32 - 1)

        def __post_init__(self): validate(self)

A new flag is one new field. A bad value is an :class:`~mission.errors.InputError` naming the
flag, the valid range and the value, so the command line prints ``modn CMD: error: --flag:
why`` and exits 2 (docs/architecture.md, "Errors"). This module imports nothing of ours but
``mission.errors``, so every layer may declare its settings with it.
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import typing
from dataclasses import dataclass, field
from typing import Any

from .errors import InputError
from .tables import markdown_table

#: metadata key of a declared field
KEY = "setting"


@dataclass(frozen=True)
class Spec:
    """What one field declares. ``low``/``high`` bound numbers (``None``: no bound on that side;
    numbers are always finite); ``choices`` bound strings; ``why`` says where an upper bound comes
    from. ``flag`` is the command-line name (default ``--field-name``); ``cli=False`` declares a
    setting that has no flag (code sets it; the check still applies)."""

    doc: str
    unit: str = ""
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    choices: tuple[str, ...] | None = None
    flag: str | None = None
    cli: bool = True
    metavar: str | None = None
    why: str = ""
    none_means: str = ""  # what leaving an optional setting unset (None) means, for --help
    required: bool = False  # the flag must be given (its default is None, its type not optional)

    def range_text(self, kind: type) -> str:
        num = _num
        if self.choices is not None:
            return "one of " + ", ".join(self.choices)
        if kind is bool:
            return "true or false"
        what = "an integer" if kind is int else "a finite number" if kind is float else "text"
        if self.low is None and self.high is None:
            return what
        if self.high is None:
            return f"{what} {'>' if self.low_open else '>='} {num(self.low)}"
        if self.low is None:
            return f"{what} {'<' if self.high_open else '<='} {num(self.high)}"
        lo, hi = ("(" if self.low_open else "["), (")" if self.high_open else "]")
        return f"{what} in {lo}{num(self.low)}, {num(self.high)}{hi}"


def _num(v: float) -> str:
    """A bound as a person writes it: 1000000000, not 1e+09."""
    return str(int(v)) if float(v).is_integer() and abs(v) < 1e16 else f"{v:g}"


def setting(default: Any, doc: str, **spec: Any):
    """A declared dataclass field (see :class:`Spec` for the keywords)."""
    return field(default=default, metadata={KEY: Spec(doc, **spec)})


def same_as(cls, name: str, default: Any = dataclasses.MISSING, **changes: Any):
    """The declaration of ``cls.name`` again, for a layer that passes the same setting on (the
    fleet harness's --max-steps is the companion's): one rule, written once."""
    f = next(f for f in dataclasses.fields(cls) if f.name == name)
    spec = dataclasses.replace(f.metadata[KEY], **changes)
    return field(default=f.default if default is dataclasses.MISSING else default, metadata={KEY: spec})


#: time acceleration: simulated seconds per wall second. One rule for every command and class
#: that takes a speed (the fleet, its clocks, the companion's clock, `modn fly`).
SPEED_RANGE = dict(low=0.0, high=1000.0, low_open=True, unit="x wall clock",
                   why="at 1000x one 50 ms tick of the fleet's scheduler is 50 simulated seconds")


def speed_setting(default: float | None, doc: str = "simulated seconds per wall second", **spec: Any):
    return setting(default, doc, **{**SPEED_RANGE, **spec})


def check_speed(value: Any, label: str = "speed") -> float:
    """The speed rule for code that takes a speed without a settings dataclass (clocks, the fleet)."""
    spec = Spec("time acceleration", **SPEED_RANGE)
    _check(spec, label, float, False, value)
    return float(value)


# ------------------------------------------------------------------ the fields of a dataclass
@dataclass(frozen=True)
class Declared:
    name: str
    kind: type          # int, float, str or bool
    optional: bool      # None is a valid value
    default: Any
    spec: Spec

    @property
    def flag(self) -> str:
        return self.spec.flag or "--" + self.name.replace("_", "-")

    @property
    def label(self) -> str:
        """How errors name it: its flag, or (no flag) its field name."""
        return self.flag if self.spec.cli else self.name


def declared(cls_or_obj) -> list[Declared]:
    """Every declared field of a settings dataclass, in declaration order."""
    cls = cls_or_obj if isinstance(cls_or_obj, type) else type(cls_or_obj)
    hints = typing.get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        spec = f.metadata.get(KEY)
        if spec is None:
            continue
        kind, optional = _kind(hints[f.name])
        out.append(Declared(f.name, kind, optional, f.default, spec))
    return out


def _kind(hint) -> tuple[type, bool]:
    args = typing.get_args(hint)
    optional = type(None) in args
    if args:
        rest = [a for a in args if a is not type(None)]
        if len(rest) != 1:
            raise TypeError(f"a setting has one type (or that type or None), not {hint!r}")
        hint = rest[0]
    if hint not in (int, float, str, bool):
        raise TypeError(f"a setting is an int, float, str or bool, not {hint!r}")
    return hint, optional


# ------------------------------------------------------------------ checks
def _short(v: Any) -> str:
    text = repr(v)
    return text if len(text) <= 60 else text[:57] + "..."


def _check(spec: Spec, label: str, kind: type, optional: bool, v: Any) -> None:
    def fail(why: str) -> None:
        extra = f"; {spec.why}" if why.startswith("must be") and spec.why and _above(spec, v) else ""
        raise InputError(f"{label}: {why}{extra} (got {_short(v)})")

    if v is None:
        if not optional:
            fail("must be given")
        return
    if kind is bool:
        if not isinstance(v, bool):
            fail("must be true or false")
        return
    if kind is str:
        if not isinstance(v, str):
            fail("must be text")
        if spec.choices is not None and v not in spec.choices:
            fail(f"must be {spec.range_text(str)}")
        return
    if isinstance(v, bool) or not _is_number(v) or (kind is int and not _is_integer(v)):
        fail(f"must be {spec.range_text(kind)}")
    if not math.isfinite(v):
        fail(f"must be {spec.range_text(kind)}")
    if _below(spec, v) or _above(spec, v):
        fail(f"must be {spec.range_text(kind)}")


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) or type(v).__module__ == "numpy" and hasattr(v, "dtype")


def _is_integer(v: Any) -> bool:
    return isinstance(v, int) or (hasattr(v, "dtype") and v.dtype.kind in "iu")


def _below(spec: Spec, v: float) -> bool:
    return spec.low is not None and (v <= spec.low if spec.low_open else v < spec.low)


def _above(spec: Spec, v: Any) -> bool:
    if spec.high is None or not _is_number(v) or isinstance(v, bool):
        return False
    return v >= spec.high if spec.high_open else v > spec.high


def validate(obj) -> None:
    """Check every declared field of a settings dataclass instance (call it in ``__post_init__``)."""
    for d in declared(obj):
        _check(d.spec, d.label, d.kind, d.optional, getattr(obj, d.name))


# ------------------------------------------------------------------ argparse
def help_text(d: Declared) -> str:
    spec = d.spec
    unit = f" [{spec.unit}]" if spec.unit else ""
    if d.kind is bool:
        return f"{spec.doc}{unit}"
    if spec.required:
        return f"{spec.doc}{unit}; {spec.range_text(d.kind)} (required)".replace("%", "%%")
    if d.default is None:
        default = spec.none_means or "unset"
    else:
        default = _num(d.default) if isinstance(d.default, float) else str(d.default)
    valid = "" if d.kind is str and spec.choices is None else f"; {spec.range_text(d.kind)}"
    return f"{spec.doc}{unit}{valid} (default: {default})".replace("%", "%%")


def add_flags(parser, cls, only: tuple[str, ...] | None = None, skip: tuple[str, ...] = ()) -> None:
    """One argparse flag per declared field of ``cls`` that has one (``only``/``skip``: field names).
    Parsing only converts text to the field's type; the range is checked when the dataclass is
    built (:func:`from_args`), so a value from a flag and one from code meet the same rule."""
    for d in declared(cls):
        if not d.spec.cli or d.name in skip or (only is not None and d.name not in only):
            continue
        if d.kind is bool:
            parser.add_argument(d.flag, dest=d.name, action="store_true", default=bool(d.default), help=help_text(d))
            continue
        kw = dict(dest=d.name, default=d.default, help=help_text(d), metavar=d.spec.metavar)
        if d.spec.required:
            kw["required"] = True
        if d.spec.choices is not None:
            kw["choices"] = d.spec.choices
        parser.add_argument(d.flag, type=_PARSE[d.kind], **kw)


def _parse_float(text: str) -> float:
    """float() without Python's extras the check refuses anyway ('1_000')."""
    return float(text.replace("_", "x"))


_parse_float.__name__ = "float"  # argparse's message: "invalid float value: 'x'"
_PARSE = {int: int, float: _parse_float, str: str}


def from_args(cls, args: argparse.Namespace, **extra: Any):
    """The settings dataclass from parsed flags (every declared field with a flag) and ``extra``."""
    values = {d.name: getattr(args, d.name) for d in declared(cls) if d.spec.cli and hasattr(args, d.name)}
    return cls(**{**values, **extra})


def flags_table(*classes) -> str:
    """A Markdown table of the flags of ``classes`` (docs/onboard.md and docs/sitl.md show it;
    tests/modn/test_flight_flags.py checks the docs hold it as generated)."""
    rows = []
    for cls in classes:
        for d in declared(cls):
            if not d.spec.cli:
                continue
            default = "required" if d.spec.required else (d.spec.none_means or "unset") if d.default is None else d.default
            rows.append([f"`{d.flag}`", default, d.spec.unit, d.spec.range_text(d.kind), d.spec.doc])
    return markdown_table(["flag", "default", "unit", "valid", "what"], rows, align="lllll")
