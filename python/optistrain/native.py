"""The native layer: the only module that imports the C++ extension ``optistrain._core``.

It re-exports the core's functions and types under ``core`` and fills the core's plain settings
structs from the settings model (:mod:`optistrain.settings`) at the binding boundary, so every
value the core uses comes from that one model. The C++ structs' own defaults are the paper's
method (for C++ users of the library); ``tests/test_settings.py`` checks they agree with
``Settings.paper()``.

The extension's interface is typed in ``_core.pyi`` beside it.
"""

from __future__ import annotations

import os

# Idle OpenMP threads sleep instead of spinning. libgomp's default lets each idle worker spin for
# up to ~300 000 pause loops after every parallel region: on a loaded machine, or between the
# ~100 short regions of a propagation, that spinning doubled the process CPU time of
# match(refine="icgn", strategy="propagate") on 2 threads (0.75 s against 0.49 s, bench/results/refine.md)
# and was charged to whatever ran next in the process. libgomp reads the variable once, when
# _core loads it: it takes effect unless the user set it or another module loaded libgomp first.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from . import _core as core  # noqa: E402  (after the OpenMP policy above)
from .settings import MatchSettings, RefineSettings

__all__ = ["SUBPIXEL", "SHAPES", "MEASURES", "STRUCTS", "core", "match_struct", "propagation_struct", "refine_struct",
           "struct_copy", "struct_fields", "struct_from_fields"]

SUBPIXEL = {"gaussian": core.Subpixel.gaussian_lm, "gaussian_3point": core.Subpixel.gaussian_3point,
            "none": core.Subpixel.none}
# "auto" runs the affine shape function first (analysis/shape_choice.py raises the order per subset).
SHAPES = {"affine": core.RefineShape.affine, "quadratic": core.RefineShape.quadratic, "auto": core.RefineShape.affine}
MEASURES = {"small": core.StrainMeasure.small, "green": core.StrainMeasure.green, "log": core.StrainMeasure.log}


def match_struct(m: MatchSettings, *, block: int, search: int, min_std: float, threads: int | None,
                 shift_iterations: int | None = None) -> core.MatchSettings:
    """The core's matching struct from the model's section, with the values resolved from the data
    (block and search by image size or context, min_std by grey-level range)."""
    s = core.MatchSettings()
    s.block = int(block)
    s.search = int(search)
    s.k = float(m.k)
    s.subpixel = SUBPIXEL[m.subpixel]
    s.fit_window = int(m.fit_window)
    s.shift_iterations = int(m.shift_iterations if shift_iterations is None else shift_iterations)
    s.shift_tolerance = float(m.shift_tolerance)
    s.min_std = float(min_std)
    s.min_score = float(m.min_score)
    s.gain, s.offset = 1.0, 0.0
    s.threads = 0 if threads is None else int(threads)
    return s


def propagation_struct(m: MatchSettings) -> core.PropagationSettings:
    """The core's propagation struct (``strategy = "propagate"``)."""
    p = core.PropagationSettings()
    p.seeds = int(m.seeds)
    p.local_search = int(m.local_search)
    p.collapse = float(m.collapse)
    return p


def refine_struct(r: RefineSettings, *, block: int, min_std: float, threads: int | None) -> core.RefineSettings:
    """The core's IC-GN struct from the model's section."""
    s = core.RefineSettings()
    s.block = int(block)
    s.shape = SHAPES[r.shape]
    s.tolerance = float(r.refine_tolerance)
    s.max_iterations = int(r.max_iterations)
    s.min_std = float(min_std)
    s.min_zncc = float(r.min_zncc)
    s.threads = 0 if threads is None else int(threads)
    return s


# The core's settings structs by name, for :func:`struct_from_fields`.
STRUCTS = {"match": core.MatchSettings, "refine": core.RefineSettings, "propagation": core.PropagationSettings}


def _field_names(cls) -> tuple[str, ...]:
    # pybind11's def_readwrite makes a property per struct field: the list is read from the binding.
    return tuple(name for name, value in vars(cls).items() if isinstance(value, property))


def struct_fields(struct) -> dict:
    """Every field of a core settings struct as plain data (numbers; enums by their integer value):
    picklable, for structs that must cross a process or machine boundary (a Dask task)."""
    out = {}
    for name in _field_names(type(struct)):
        value = getattr(struct, name)
        out[name] = int(value) if hasattr(type(value), "__members__") else value
    return out


def struct_from_fields(kind: str, fields: dict, **changes):
    """The core struct `kind` (a key of :data:`STRUCTS`) with the values of :func:`struct_fields`,
    then `changes` (e.g. ``threads=1``)."""
    s = STRUCTS[kind]()
    for name, value in {**fields, **changes}.items():
        current = getattr(s, name)  # AttributeError for a field the struct does not have
        setattr(s, name, type(current)(value) if hasattr(type(current), "__members__") else value)
    return s


def struct_copy(struct, **changes):
    """A copy of a core settings struct, with some fields changed."""
    kind = next(k for k, cls in STRUCTS.items() if isinstance(struct, cls))
    return struct_from_fields(kind, struct_fields(struct), **changes)
