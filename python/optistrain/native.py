"""The native layer: the only module that imports the C++ extension ``optistrain._core``.

It re-exports the core's functions and types under ``core`` and fills the core's plain settings
structs from the settings model (:mod:`optistrain.settings`) at the binding boundary, so every
value the core uses comes from that one model. The C++ structs' own defaults are the paper's
method (for C++ users of the library); ``tests/test_settings.py`` checks they agree with
``Settings.paper()``.

The extension's interface is typed in ``_core.pyi`` beside it.
"""

from __future__ import annotations

from . import _core as core
from .settings import MatchSettings, RefineSettings

__all__ = ["SUBPIXEL", "SHAPES", "MEASURES", "core", "match_struct", "propagation_struct", "refine_struct",
           "struct_with"]

SUBPIXEL = {"gaussian": core.Subpixel.gaussian_lm, "gaussian_3point": core.Subpixel.gaussian_3point,
            "none": core.Subpixel.none}
SHAPES = {"affine": core.RefineShape.affine, "quadratic": core.RefineShape.quadratic}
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
    s.min_std = float(min_std)
    s.min_score = float(m.min_score)
    s.gain, s.offset = 1.0, 0.0
    s.threads = 0 if threads is None else int(threads)
    return s


def struct_with(struct, **changes):
    """A copy of one of the core's settings structs with some fields changed (the original is kept:
    a tracker reuses its struct every frame). The fields are the struct's bound attributes."""
    copy = type(struct)()
    for name, attr in vars(type(struct)).items():
        if isinstance(attr, property) and attr.fset is not None:
            setattr(copy, name, changes.pop(name) if name in changes else getattr(struct, name))
    if changes:
        raise AttributeError(f"{type(struct).__name__} has no field {', '.join(changes)}")
    return copy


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
