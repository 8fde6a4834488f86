"""Option lists for docstrings and help texts, written from the settings model."""

from __future__ import annotations

import textwrap

from .model import OPTION, OPTIONS, SECTION_OF, Settings

__all__ = ["markdown_table", "options_section"]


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


def markdown_table(sections: tuple[str, ...] | None = None) -> str:
    """The reference table of the options (README, documentation): one row per option with its
    section, default in each preset, unit and help."""
    default, paper = Settings.default().to_dict(), Settings.paper().to_dict()
    lines = ["| option | section | default | `paper()` | unit | meaning |", "|---|---|---|---|---|---|"]
    for key, o in OPTION.items():
        if sections is not None and SECTION_OF[key] not in sections:
            continue
        d = o.describe_default()
        p = d if paper[key] == default[key] else ("none" if paper[key] is None else repr(paper[key]))
        lines.append(f"| `{key}` | {SECTION_OF[key]} | {d} | {p if p != d else '='} | {o.unit} | {o.help} |")
    return "\n".join(lines) + "\n"

