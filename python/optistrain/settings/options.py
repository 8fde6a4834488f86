"""One option of the settings model: its default, unit, allowed values and help, and the one
validation rule every entry point (Python keywords, TOML keys, command-line flags) goes through.

An option is a dataclass field made by :func:`option`; its metadata is an :class:`Option`. The
error messages name the option and say what is allowed, in one line.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import numbers
from dataclasses import dataclass
from typing import Any

__all__ = ["INT_MAX", "Option", "SettingsError", "SettingsTypeError", "option", "option_of", "unknown_key"]

# The C++ core takes its integers as `int`: nothing larger may reach it.
INT_MAX = 2**31 - 1


class SettingsError(ValueError):
    """An option with an unknown name, a wrong type or an impossible value."""


class SettingsTypeError(SettingsError, TypeError):
    """An option given a value of the wrong type (a SettingsError and a TypeError)."""


@dataclass(frozen=True)
class Option:
    """What one option is and what it allows.

    kind : str
        "int", "float", "str", "bool", "path", "update" (policy name or an integer N),
        "roi" (four numbers or a mask image path), "point" (two numbers), "gauges" (array of tables).
    default : Any
        Its value when not given. ``None`` means "chosen from the data" and `auto` says how.
    help : str
        One line: what it does.
    unit : str
        "px", "px or mm", "grid units", "s", ... or "" for a dimensionless number or a word.
    choices : tuple, optional
        Allowed values; ``None`` among them is written "none" in TOML and on the command line.
    minimum, maximum : float, optional
        Inclusive bounds of numbers.
    odd : bool
        Odd integers only.
    required : bool
        No default: the option must be given (run configurations: ``images``).
    auto : str
        What a default of ``None`` resolves to.
    """

    key: str
    kind: str
    default: Any
    help: str
    unit: str = ""
    choices: tuple | None = None
    minimum: float | None = None
    maximum: float | None = None
    odd: bool = False
    required: bool = False
    auto: str = ""

    @property
    def flag(self) -> str:
        """Its command-line flag: ``shift_iterations`` -> ``--shift-iterations``."""
        return "--" + self.key.replace("_", "-")

    def allowed(self) -> str:
        """What values are allowed, in words (used by help texts and error messages)."""
        words = {"int": "an integer", "float": "a number", "str": "a string", "path": "a path",
                 "bool": "true or false",
                 "update": f"one of {', '.join(_word(c) for c in self.choices or ())} or an integer N (every N frames)",
                 "roi": "[x0, y0, x1, y1] (px, frame 0) or the path of a mask image (non-zero = inside)",
                 "gauges": "an array of tables ([[gauges]]), each with name, type and its geometry",
                 "point": "two numbers [x, y]"}[self.kind]
        if self.choices and self.kind != "update":
            words = f"one of {', '.join(_word(c) for c in self.choices)}"
        if self.minimum is not None and self.maximum is not None and self.maximum < INT_MAX:
            words += f" from {self.minimum:g} to {self.maximum:g}"
        elif self.minimum is not None:
            words += f" >= {self.minimum:g}"
        elif self.maximum is not None:
            words += f" <= {self.maximum:g}"
        if self.odd:
            words += ", odd"
        if self.default is None and not self.required and self.kind not in ("path", "roi"):
            words += " or none (" + (self.auto or "not set") + ")"
        return words

    def describe_default(self) -> str:
        """The default in words, for help texts and the reference tables."""
        if self.default is None:
            return self.auto or "none"
        return _word(self.default)

    def check(self, value, where: str = "", missing_ok: bool = False):
        """`value` converted to the option's canonical type, or SettingsError naming the option
        (a required option may be left out only with `missing_ok`)."""
        name = f"{where}{self.key}"

        def bad(detail: str = "", kind=SettingsError) -> SettingsError:
            return kind(f"{name} must be {self.allowed()}{detail}, got {value!r}")

        def wrong_type() -> SettingsError:
            return bad(kind=SettingsTypeError)

        if isinstance(value, str) and value.lower() == "none" and (
                None in (self.choices or ()) or (self.default is None and not self.required)):
            value = None
        if value is None:
            if self.required and missing_ok:
                return None
            if self.required:
                raise SettingsError(f"{name} is required: {self.help}")
            if self.default is None or None in (self.choices or ()):
                return None
            raise bad()
        kind = self.kind
        if kind == "update":
            if isinstance(value, str) and value.isdigit():
                value = int(value)
            if isinstance(value, bool):
                raise bad()
            if _is_int(value):
                if value < 1 or value > INT_MAX:
                    raise bad()
                return int(value)
            if value not in self.choices:
                raise bad()
            return value
        if kind == "roi":
            if isinstance(value, str) and value:
                return value
            if isinstance(value, (list, tuple)) and len(value) == 4 and all(_is_number(v) for v in value):
                x0, y0, x1, y1 = (float(v) for v in value)
                if not (x1 > x0 and y1 > y0):
                    raise bad(" with x1 > x0 and y1 > y0")
                return [x0, y0, x1, y1]
            raise bad()
        if kind == "point":
            if isinstance(value, (list, tuple)) and len(value) == 2 and all(_is_number(v) for v in value):
                return [float(v) for v in value]
            raise bad()
        if kind == "gauges":
            if not isinstance(value, (list, tuple)):
                raise bad()
            return list(value)  # each table is checked by the run configuration's gauge rules
        if kind == "bool":
            if type(value).__name__ not in ("bool", "bool_"):
                raise wrong_type()
            return bool(value)
        if kind == "int":
            if not _is_int(value):
                raise wrong_type()
            value = int(value)
        elif kind == "float":
            if not isinstance(value, numbers.Real) or isinstance(value, bool):
                raise wrong_type()
            if not _is_number(value):
                raise bad()
            value = float(value)
        elif kind in ("str", "path"):
            if not isinstance(value, str):
                raise wrong_type()
            if not value:
                raise bad()
        if self.choices and value not in self.choices:
            raise bad()
        if self.minimum is not None and value < self.minimum:
            raise bad()
        if kind == "int" and value > INT_MAX:
            raise SettingsError(f"{name} must be <= {INT_MAX}, got {value!r} (the core's integers are 32-bit)")
        if kind == "int" and self.maximum is not None and value > self.maximum:
            raise bad()
        if kind == "float" and self.maximum is not None and value > self.maximum:
            raise bad()
        if self.odd and value % 2 == 0:
            raise bad()
        return value


def _is_int(value) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def _is_number(value) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(float(value))


def _word(value) -> str:
    return "none" if value is None else repr(value)


def option(default, help: str, kind: str, **meta) -> dataclasses.Field:
    """A settings-model field: `default` plus its :class:`Option` metadata (key filled in later)."""
    return dataclasses.field(default=default, metadata={"option": dict(kind=kind, default=default, help=help,
                                                                      **meta)})


def option_of(f: dataclasses.Field) -> Option:
    """The :class:`Option` of a settings dataclass field."""
    return Option(key=f.name, **f.metadata["option"])


def unknown_key(key: str, allowed, where: str = "") -> SettingsError:
    """The error for an option name that does not exist, with the closest name as a hint."""
    close = difflib.get_close_matches(key, list(allowed), n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    return SettingsError(f"unknown option {key!r}{where}{hint}; allowed: {', '.join(allowed)}")
