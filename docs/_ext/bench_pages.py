"""Sphinx extension: one page per benchmark result file, generated at build time.

Every ``bench/results/*.md`` gets a stub page in ``docs/_generated/bench/`` that includes it (MyST
``{include}``), so a new result file appears on the site without editing the docs and the tables
are never copied. ``docs/benchmarks.md`` lists the stubs with a glob toctree.
"""

from __future__ import annotations

from pathlib import Path

RESULTS = Path(__file__).resolve().parents[2] / "bench" / "results"
OUT = Path(__file__).resolve().parents[1] / "_generated" / "bench"


def write_stubs(app) -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    wanted = {}
    for md in sorted(RESULTS.glob("*.md")):
        rel = Path("..", "..", "..", "bench", "results", md.name).as_posix()
        wanted[md.name] = f"```{{include}} {rel}\n:relative-images:\n```\n"
    for old in OUT.glob("*.md"):
        if old.name not in wanted:
            old.unlink()
    for name, text in wanted.items():
        stub = OUT / name
        # Rewrite only on change, so Sphinx does not rebuild the page every time.
        if not stub.is_file() or stub.read_text(encoding="utf-8") != text:
            stub.write_text(text, encoding="utf-8")


def setup(app):
    app.connect("builder-inited", write_stubs)
    return {"version": "1", "parallel_read_safe": True, "parallel_write_safe": True}
