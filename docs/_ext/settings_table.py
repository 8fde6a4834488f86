"""Sphinx directive ``settings-table``: the reference table of every option, generated from the
package's own option declarations, so the page cannot drift from the code.

Source of the options (:func:`option_sections`): the settings model ``optistrain.settings`` when
the installed package has one (its ``OPTIONS``: section name -> options), else the single table of
run options ``optistrain.config.OPTIONS``. An option needs ``key``, ``help`` and ``allowed()``;
``unit`` and ``describe_default()`` are used when present.

In a page (MyST)::

    ```{settings-table}
    ```
"""

from __future__ import annotations

import importlib
import importlib.util

from docutils import nodes
from sphinx.util.docutils import SphinxDirective

COLUMNS = (("option", 18), ("allowed values", 26), ("unit", 8), ("default", 14), ("meaning", 44))


def option_sections() -> list[tuple[str, list]]:
    """(section name, options) pairs, in declaration order."""
    model = importlib.import_module("optistrain.settings")
    return [(name, list(options)) for name, options in model.OPTIONS.items()]


def default_text(option) -> str:
    if getattr(option, "required", False):
        return "required"
    if hasattr(option, "describe_default"):
        return option.describe_default()
    return "none" if option.default is None else repr(option.default)


def _cell(*children) -> nodes.entry:
    entry = nodes.entry()
    entry += nodes.paragraph("", "", *children)
    return entry


def _row(cells) -> nodes.row:
    row = nodes.row()
    for cell in cells:
        row += cell
    return row


def option_table(title: str, options) -> nodes.table:
    # The unit column only where the options declare units (the run-option table has none).
    with_unit = any(getattr(o, "unit", "") for o in options)
    columns = [c for c in COLUMNS if with_unit or c[0] != "unit"]
    table = nodes.table(classes=["settings-table"])
    table += nodes.title(text=title)
    group = nodes.tgroup(cols=len(columns))
    table += group
    for _, width in columns:
        group += nodes.colspec(colwidth=width)
    head = nodes.thead()
    head += _row(_cell(nodes.Text(name)) for name, _ in columns)
    group += head
    body = nodes.tbody()
    for o in options:
        flag = "--" + o.key.replace("_", "-")
        cells = [_cell(nodes.literal(text=o.key), nodes.Text(" "), nodes.literal(text=flag)),
                 _cell(nodes.Text(o.allowed()))]
        if with_unit:
            cells.append(_cell(nodes.Text(getattr(o, "unit", "") or "")))
        cells += [_cell(nodes.Text(default_text(o))), _cell(nodes.Text(o.help))]
        body += _row(cells)
    group += body
    return table


class SettingsTable(SphinxDirective):
    """Every option of every section: its TOML key and flag, allowed values, unit, default, help."""

    has_content = False

    def run(self):
        out = []
        for name, options in option_sections():
            if not options:
                continue
            out.append(option_table(f"{name} options", options))
        if not out:
            raise self.error("settings-table: the package declares no options")
        return out


def setup(app):
    app.add_directive("settings-table", SettingsTable)
    return {"version": "1", "parallel_read_safe": True, "parallel_write_safe": True}
