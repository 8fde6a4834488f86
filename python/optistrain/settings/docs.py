"""Option lists for docstrings and help texts, written from the settings model."""

from __future__ import annotations

import textwrap

from .model import OPTION, OPTIONS

__all__ = ["options_section"]


def options_section(sections: tuple[str, ...], extra: tuple[str, ...] = (), indent: int = 4) -> str:
    """A numpydoc ``Other Parameters`` section listing every option of `sections` (and the
    options named in `extra`) with its allowed values, unit, default and help."""
    keys = [o.key for name in sections for o in OPTIONS[name]] + list(extra)
    pad = " " * indent
    lines = ["", f"{pad}Other Parameters", f"{pad}----------------",
             f"{pad}Every option below can be given by name as a keyword (it overrides `settings`).", ""]
    for key in keys:
        o = OPTION[key]
        unit = f", {o.unit}" if o.unit else ""
        lines.append(f"{pad}{o.key} : {o.allowed()}{unit}")
        body = f"{o.help[0].upper()}{o.help[1:]}. Default: {o.describe_default()}."
        lines.extend(textwrap.wrap(body, width=100, initial_indent=pad + "    ", subsequent_indent=pad + "    "))
    return "\n".join(lines) + "\n"
