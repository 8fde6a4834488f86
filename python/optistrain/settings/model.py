"""The settings model: every option of optistrain once, with its default, unit, allowed values and
help text, in four frozen sections.

=============  ===============================================================================
section        what it holds
=============  ===============================================================================
``match``      two-image block matching: blocks, CSM search, sub-pixel fit, post-processing
``refine``     IC-GN sub-pixel refinement with a shape function (``refine = "icgn"``)
``track``      sequences: base-image updates, search-centre prediction, recovery of lost points
``run``        a run of the command line: inputs, calibration, strain, gauges, output, threads
=============  ===============================================================================

Option names are unique across the sections, so a flat ``name = value`` (a keyword argument of
:func:`optistrain.match` or :func:`optistrain.track`, a TOML key, a command-line flag) says which
option it is. Everything else is derived from this file: the command-line flags and their help,
the TOML validation, the reference tables of the documentation, and the C++ structs (filled at the
binding boundary by :mod:`optistrain.native`); a test fails when any of them drifts.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from .options import INT_MAX, Option, SettingsError, option, option_of, unknown_key

# What ``search = None`` means: a pair has no prediction, a sequence searches around one.
SEARCH_PAIR = 16
SEARCH_TRACK = 4

__all__ = ["SEARCH_PAIR", "SEARCH_TRACK", "MatchSettings", "RefineSettings", "RunSettings", "Settings", "TrackSettings"]


@dataclass(frozen=True)
class MatchSettings:
    """Two-image block matching (method.md §2-§5)."""

    block: int | None = option(None, "block side", "int", unit="px", minimum=3, maximum=4096,
                               auto="by image size: 16 px up to 1 Mpx, 32 px up to 5 Mpx, 64 px above (method.md §2)")
    step: int | None = option(None, "grid spacing of the points", "int", unit="px", minimum=1,
                              auto="block // 2")
    search: int | None = option(None, "half-width of the integer search window around each point's search centre",
                                "int", unit="px", minimum=0,
                                auto=f"{SEARCH_PAIR} for an image pair; {SEARCH_TRACK} around the predicted position when "
                                "tracking")
    k: float = option(0.2, "CSM weight of the NMSE term, CSM = R / (1 + k NMSE); 0 gives plain ZNCC", "float",
                      minimum=0.0, maximum=1e6)
    subpixel: str = option("gaussian", "sub-pixel estimator: the paper's 2-D Gaussian Levenberg-Marquardt fit, "
                           "the closed-form 3-point Gaussian, or the integer peak only", "str",
                           choices=("gaussian", "gaussian_3point", "none"))
    fit_window: int = option(3, "side of the CSM neighbourhood the Gaussian is fitted to", "int", unit="px",
                             choices=(3, 5))
    shift_iterations: int = option(2, "image-shift refinement after the Gaussian fit: the current block is resampled "
                                   "(Keys bicubic) at the estimate and the fit repeated, at most this many times "
                                   "(0: the paper's method; not used with refine = 'icgn')", "int",
                                   minimum=0, maximum=20)
    shift_tolerance: float = option(0.05, "image-shift refinement stops after a step whose correction is below this "
                                    "(0.05 measured best against 0.001: the full search's RMS bias over a 0-1 px sweep "
                                    "0.0011 px against 0.0027, propagation as accurate with one step in most places; "
                                    "bench/peak_locking_propagate.py)", "float", unit="px", minimum=0.0, maximum=1.0)
    strategy: str = option("full", "'full' searches the whole window at every point; 'propagate' at a few seeds, "
                           "then around the best matched neighbour's displacement (faster, same result where the "
                           "field is continuous; pairs only)", "str", choices=("full", "propagate"))
    normalize: bool = option(True, "map the current image's grey levels linearly onto the reference's (global gain "
                             "and offset) before the CSM, so a lighting change does not bias NMSE", "bool")
    outliers: str | None = option("rms", "anomalous-vector replacement: the paper's neighbour-RMS test, the "
                                  "normalised median test, or none", "str", choices=("rms", "median", None))
    outlier_factor: float = option(0.5, "RMS test: a component is anomalous when it differs from the neighbours' "
                                   "mean by more than factor x their RMS (the paper's half-RMS threshold)", "float",
                                   minimum=0.0, maximum=1e6)
    outlier_floor: float = option(1.0, "RMS test: smallest difference ever called anomalous (keeps the test from "
                                  "rejecting noise where the displacement is near zero)", "float", unit="px",
                                  minimum=0.0, maximum=1e9)
    median_threshold: float = option(2.0, "median test: threshold on the normalised residual", "float",
                                     minimum=0.0, maximum=1e6)
    median_eps: float = option(0.1, "median test: noise level added to the neighbours' median residual", "float",
                               unit="px", minimum=0.0, maximum=1e9)
    smooth: float | None = option(None, "Gaussian smoothing of the displacement field, sigma (0: off)", "float",
                                  unit="grid units", minimum=0.0, maximum=100.0,
                                  auto="with refine = 'icgn' 0.5 where the displacement scatter predicted from the "
                                  "measured noise exceeds 0.01 px; else 0.5 only at the points where smoothing "
                                  "changes the field by no more than 0.62 x that scatter (where it is flat at the "
                                  "noise level; smoothing curved parts would only blur fine detail; "
                                  "optistrain.analysis.noise; track() uses 0.5); 0.5 without (the paper's value)")
    min_std: float | None = option(None, "blocks whose grey-level standard deviation is at most this are "
                                   "low_texture", "float", unit="grey levels", minimum=0.0,
                                   auto="0.3 % of the reference image's grey-level range")
    min_score: float = option(0.5, "peaks with CSM below this are low_score (no reliable match)", "float",
                              minimum=-1.0, maximum=1.0)
    seeds: int = option(9, "strategy = 'propagate': number of full-search seed points", "int", minimum=1)
    local_search: int = option(2, "strategy = 'propagate': search half-width around a neighbour's displacement",
                               "int", unit="px", minimum=1)
    collapse: float = option(0.75, "strategy = 'propagate': a full search where the score falls below this times "
                             "the neighbour's", "float", minimum=0.0, maximum=1.0)
    prefilter: float | None = option(None, "Gaussian blur of both images before matching, sigma (0: off)", "float",
                                     unit="px", minimum=0.0, maximum=20.0,
                                     auto="1.0 where the noise measured by IC-GN dominates the speckle's gradients "
                                     "(noise-to-gradient ratio > 1, optistrain.analysis.noise) or IC-GN moved more "
                                     "than 1 % of its seeds beyond the texture's capture range 1 / (4 f_rms) "
                                     "(optistrain.analysis.capture); the pair is matched again; else 0; 0 without "
                                     "refine = 'icgn' and in track()")


@dataclass(frozen=True)
class RefineSettings:
    """IC-GN sub-pixel refinement (inverse-compositional Gauss-Newton on the zero-normalised SSD)."""

    refine: str | None = option("auto", "sub-pixel refinement after the CSM match: none (the paper's method), "
                                "'icgn' (IC-GN with a shape function; most accurate, and gives the pointwise strain "
                                "of strain_method = 'shape'), or 'auto': 'icgn' in match() (measured best on every "
                                "pair of bench/hard_images.py) and in track() (5-7x more accurate on the sequences of "
                                "bench/track_defaults.py)",
                                "str", choices=("auto", None, "icgn"))
    shape: str = option("auto", "IC-GN shape function: first order (6 parameters), second order (12), or 'auto': "
                        "affine, and quadratic in the subsets where an F-test finds the affine residual structured "
                        "(match only; track uses affine; optistrain.analysis.shape_choice)", "str",
                        choices=("auto", "affine", "quadratic"))
    refine_tolerance: float = option(1e-3, "IC-GN convergence threshold on the parameter update", "float",
                                     unit="px", minimum=1e-6, maximum=1e3)
    max_iterations: int = option(50, "IC-GN iteration cap; a point not converged by then is refine_failed", "int",
                                 minimum=1, maximum=1000)
    min_zncc: float = option(0.5, "refined subsets whose ZNCC ends below this are refine_failed", "float",
                             minimum=-1.0, maximum=1.0)
    refine_retry: bool = option(True, "second IC-GN try for the points refused (low_score, search_edge, "
                                "refine_failed), started from the median of their valid neighbours' solution, then "
                                "in match() for those still refused a third with half-size subsets from each valid "
                                "neighbour's solution (motion boundaries); kept where it converges (and in track(), "
                                "with 4x the iteration cap, where the CSM there passes min_score; "
                                "optistrain.analysis.recovery, optistrain.analysis.tracking.retry)", "bool")


@dataclass(frozen=True)
class TrackSettings:
    """Sequences (method.md §6): base-image updates and the prediction of each point's search centre."""

    update: Any = option("auto", "base-image policy: 'first' (every frame against frame 0), 'previous' (chaining), "
                         "'every' (every `every` frames; an integer N means every N), 'displacement' (when a point "
                         "has moved max_displacement since the base), 'auto' (that, or when the median CSM falls "
                         "below min_quality times its value on the base's first frame)", "update",
                         choices=("auto", "first", "previous", "every", "displacement"))
    every: int = option(10, "frames per base image with update = 'every'", "int", minimum=1)
    max_displacement: float | None = option(None, "displacement since the base that triggers an update", "float",
                                            unit="px, or mm with a scale", minimum=0.0, auto="not used")
    min_quality: float = option(0.9, "update = 'auto': relative quality threshold", "float", minimum=0.0,
                                maximum=1.0)
    predict: str = option("velocity", "search-centre prediction: extrapolate the last increment, or the last "
                          "position only", "str", choices=("velocity", "previous"))
    research: str | None = option("neighbours", "re-search of the points a frame lost (search_edge, low_score, "
                                  "fit_failed, refine_failed, or a window outside the image) before they are given "
                                  "up: 'neighbours' searches again around the displacement their valid neighbours "
                                  "predict, then in windows x4 wider up to max_search (a widened match is kept only "
                                  "where a neighbour agrees); 'widen' only widens around each point's prediction; "
                                  "none: lost points stay lost (the paper's method)", "str",
                                  choices=("neighbours", "widen", None))
    icgn_start: str = option("prediction", "where a point valid in the previous frame against the same base starts: "
                             "'prediction' from its predicted sub-pixel displacement, without the integer CSM search "
                             "(IC-GN from there with refine = 'icgn'; else image-shift steps from there, which needs "
                             "shift_iterations > 0); where that fails it is searched as before; 'search': the CSM "
                             "search every frame", "str", choices=("prediction", "search"))
    max_search: int = option(64, "largest search half-width of the re-search (bounded by the image); only points "
                             "valid in the previous frame are widened", "int", unit="px", minimum=1, maximum=65536)
    scale: float | None = option(None, "millimetres per pixel (a known uniform scale, when there is no calibration)",
                                 "float", unit="mm/px", minimum=1e-12, auto="pixels")


@dataclass(frozen=True)
class RunSettings:
    """A run of the command line (``optistrain run``): inputs, strain, gauges, output, execution."""

    images: str | None = option(None, "frames of the test: a folder (natural order), a glob, a multi-page TIFF or "
                                "a video", "path", required=True)
    pattern: str | None = option(None, "glob of the frame files inside the images folder (e.g. '*.tif')", "str")
    roi: Any = option(None, "region of interest in frame 0: only blocks whose centre is inside are measured", "roi")
    calibration: str | None = option(None, "calibration JSON written by 'optistrain calibrate' (undistortion and "
                                     "mm)", "path")
    strain_window: int = option(5, "strain window: grid points per side of the local plane fit", "int", minimum=3,
                                maximum=101, odd=True)
    strain_method: str = option("fit", "strain from a local plane fit of the displacements ('fit'), the paper's "
                                "differences ('differences'), or each subset's IC-GN shape function ('shape', needs "
                                "refine = 'icgn')", "str", choices=("fit", "differences", "shape"))
    strain_support: float = option(0.5, "least fraction of a strain window's measurable points (neither "
                                   "low_texture nor outside) that must be valid, spread over half its rows and "
                                   "columns, for the point to have a strain ('fit' and 'differences'; 0: any 3 "
                                   "non-collinear points, the paper's method)", "float", minimum=0.0, maximum=1.0)
    strain_measure: str = option("small", "strain tensor shown in maps", "str", choices=("small", "green", "log"))
    fps: float | None = option(None, "frame rate (gives a time axis; videos carry their own)", "float",
                               unit="frames/s", minimum=1e-9)
    load: str | None = option(None, "CSV of the testing machine's force: columns time (s) or frame, then force (N)",
                              "path")
    area: float | None = option(None, "cross-section area of the specimen (stress = force / area)", "float",
                                unit="mm^2", minimum=1e-12)
    gauges: tuple = option((), "virtual gauges read from the displacement field", "gauges")
    threads: int | None = option(None, "OpenMP threads (more than 256 are capped); results do not depend on it",
                                 "int", minimum=1, auto="all cores")
    out: str = option("results.h5", "results file (HDF5) to write", "path")


SECTIONS: dict[str, type] = {"match": MatchSettings, "refine": RefineSettings, "track": TrackSettings,
                             "run": RunSettings}


def _options_of(cls) -> tuple[Option, ...]:
    return tuple(option_of(f) for f in dataclasses.fields(cls))


OPTIONS: dict[str, tuple[Option, ...]] = {name: _options_of(cls) for name, cls in SECTIONS.items()}
OPTION: dict[str, Option] = {o.key: o for opts in OPTIONS.values() for o in opts}
SECTION_OF: dict[str, str] = {o.key: name for name, opts in OPTIONS.items() for o in opts}
assert len(OPTION) == sum(len(v) for v in OPTIONS.values()), "option names must be unique across sections"


def _checked(cls, values: dict):
    out = {}
    for o in OPTIONS[_name_of(cls)]:
        if o.key in values:
            out[o.key] = o.check(values[o.key])
    return cls(**out)


def _name_of(cls) -> str:
    return next(name for name, c in SECTIONS.items() if c is cls)


@dataclass(frozen=True)
class Settings:
    """All settings of optistrain, in four sections (see the module docstring).

    Build one from a preset and flat overrides::

        s = Settings.default().replace(block=24, refine="icgn")
        s.match.block, s.refine.refine        # 24, "icgn"
        Settings.paper()                      # the paper's method exactly (method.md, line by line)

    Every value is validated when the object is made: an unknown name, a wrong type or an
    impossible value raises :class:`SettingsError` (a ValueError) naming the option.
    """

    match: MatchSettings = dataclasses.field(default_factory=MatchSettings)
    refine: RefineSettings = dataclasses.field(default_factory=RefineSettings)
    track: TrackSettings = dataclasses.field(default_factory=TrackSettings)
    run: RunSettings = dataclasses.field(default_factory=RunSettings)

    def __post_init__(self):
        for name, cls in SECTIONS.items():
            section = getattr(self, name)
            if not isinstance(section, cls):
                raise SettingsError(f"Settings.{name} must be a {cls.__name__}, got {type(section).__name__}")
            for o in OPTIONS[name]:
                value = getattr(section, o.key)
                if o.required and value is None:
                    continue  # checked where the option is needed (a run needs images)
                checked = o.check(value)
                if checked != value or type(checked) is not type(value):
                    object.__setattr__(section, o.key, checked)
        self._check_consistency()

    def _check_consistency(self) -> None:
        r, m, t, run = self.refine, self.match, self.track, self.run
        if r.refine != "icgn" and r.shape == "quadratic":
            raise SettingsError(f"shape = {r.shape!r} only applies with refine = 'icgn'")
        if t.update == "displacement" and t.max_displacement is None:
            raise SettingsError("update = 'displacement' needs max_displacement (px, or mm with a scale)")
        if run.strain_method == "shape" and r.refine != "icgn":
            raise SettingsError("strain_method = 'shape' needs refine = 'icgn' (the IC-GN shape functions)")
        if run.load is not None and run.area is None:
            raise SettingsError("load needs area (the cross-section, mm^2) to compute stress")
        if m.block is not None and m.step is not None and m.step > 4 * m.block:
            raise SettingsError(f"step must be at most 4 x block ({4 * m.block}), got {m.step}")

    # -- presets ---------------------------------------------------------------------------------
    @classmethod
    def default(cls) -> Settings:
        """The defaults: the best measured choice (see the README's settings table)."""
        return cls()

    @classmethod
    def paper(cls) -> Settings:
        """The method of Rodriguez et al. (2011) exactly, as ``../shared/docs/method.md`` states it.

        Line by line against method.md:

        - §2 blocks N x N, N by image size, no pyramid: ``block = None`` (16/32/64 px),
          ``step = None`` (N/2), ``strategy = "full"`` over ``±search`` (default 16 px).
        - §3 CSM = R / (1 + k NMSE), k = 0.2: ``k = 0.2``; no brightness normalisation
          (``normalize = False``), no score threshold (``min_score = -1``), only constant blocks
          refused (``min_std = 0``).
        - §4 2-D Gaussian LM on 3 x 3: ``subpixel = "gaussian"``, ``fit_window = 3``; no image-shift
          iterations (``shift_iterations = 0``), no IC-GN (``refine = None``, ``refine_retry = False``), no
          prefilter (``prefilter = 0``).
        - §5.1 anomalous vectors, half the neighbours' RMS: ``outliers = "rms"``,
          ``outlier_factor = 0.5``, no floor (``outlier_floor = 0``).
        - §5.2 Gaussian smoothing: ``smooth = 0.5`` grid units.
        - §6 base updated every N frames, search centred on the point's current position:
          ``update = "every"``, ``every = 10``, ``predict = "previous"``; every point searched
          every frame (``icgn_start = "search"``); lost points are not searched again
          (``research = None``).
        - §8 strain from differences of neighbouring blocks: ``strain_support = 0`` (any three
          non-collinear valid neighbours give a strain).
        """
        return cls().replace(normalize=False, min_score=-1.0, min_std=0.0, shift_iterations=0, refine=None,
                             prefilter=0.0, refine_retry=False, shape="affine", outliers="rms", outlier_factor=0.5,
                             outlier_floor=0.0, smooth=0.5,
                             strategy="full", subpixel="gaussian", fit_window=3, k=0.2, update="every", every=10,
                             predict="previous", icgn_start="search", research=None, strain_support=0.0)

    # -- values resolved from the settings alone ---------------------------------------------------
    def for_entry(self, entry: str) -> Settings:
        """These settings with ``refine = "auto"`` resolved for `entry` (IC-GN in both) and, for "track", ``smooth = None``, ``prefilter = None`` and ``shape = "auto"`` resolved
        as before issue 15 (0.5, 0 and affine: a sequence's noise is not measured)."""
        out = self
        if self.refine.refine == "auto":
            out = out.replace(refine="icgn")
        if entry == "track":
            if out.match.prefilter is None:
                out = out.replace(prefilter=0.0)
            if out.match.smooth is None:
                out = out.replace(smooth=0.5)
            if out.refine.shape == "auto":
                out = out.replace(shape="affine")   # the per-subset choice is made by match() only
        return out

    def smooth_sigma(self) -> float:
        """``smooth`` resolved without measuring the images (grid units): its value, or with
        ``smooth = None`` 0 when IC-GN refines (each subset already averages the field; smoothing on
        top only blurs fine detail: 0.140 px instead of 0.188 on a 60 px sinusoid,
        bench/hard_images.py) and the paper's 0.5 without. :func:`optistrain.match` smooths the
        noisy pairs it measures (:meth:`optistrain.analysis.noise.NoiseEstimate.smooth_sigma`)."""
        if self.match.smooth is not None:
            return self.match.smooth
        return 0.0 if self.refine.refine is not None else 0.5

    # -- flat access -----------------------------------------------------------------------------
    def replace(self, **overrides) -> Settings:
        """A copy with some options changed, by their flat names (``block=24``)."""
        per_section: dict[str, dict] = {}
        for key, value in overrides.items():
            if key not in SECTION_OF:
                raise unknown_key(key, OPTION)
            per_section.setdefault(SECTION_OF[key], {})[key] = OPTION[key].check(value, missing_ok=True)
        changed = {name: dataclasses.replace(getattr(self, name), **values) for name, values in per_section.items()}
        return dataclasses.replace(self, **changed)

    def to_dict(self) -> dict:
        """Every option by its flat name (plain data: picklable, JSON- and TOML-friendly)."""
        return {o.key: _plain(getattr(getattr(self, SECTION_OF[o.key]), o.key)) for o in OPTION.values()}

    @classmethod
    def from_dict(cls, values: dict, base: Settings | None = None) -> Settings:
        """`base` (default: :meth:`default`) with the options of a flat dict."""
        return (base or cls.default()).replace(**values)

    def __getitem__(self, key: str):
        """The value of an option by its flat name: ``settings["block"]``."""
        if key not in SECTION_OF:
            raise unknown_key(key, OPTION)
        return getattr(getattr(self, SECTION_OF[key]), key)


def _plain(value):
    if isinstance(value, tuple):
        return list(value)
    return value


def with_overrides(settings: Settings | None, overrides: dict, sections: tuple[str, ...], where: str,
                   extra: tuple[str, ...] = ()) -> Settings:
    """`settings` (default: ``Settings.default()``) with the keyword `overrides` of a function that
    takes the options of `sections` (and `extra`), validated; `where` names the function."""
    if settings is None:
        settings = Settings.default()
    elif not isinstance(settings, Settings):
        raise TypeError(f"settings must be an optistrain.Settings (e.g. Settings.paper()), got "
                        f"{type(settings).__name__}; give other options by name (e.g. block=32)")
    check_section_keys(overrides, sections, where, extra)
    return settings.replace(**overrides)


def check_section_keys(keys, sections: tuple[str, ...], where: str, extra: tuple[str, ...] = ()) -> None:
    """Refuse option names outside `sections` and `extra` (e.g. a tracking option passed to ``match``)."""
    allowed = [o.key for name in sections for o in OPTIONS[name]] + list(extra)
    for key in keys:
        if key not in allowed:
            if key in SECTION_OF:
                raise SettingsError(f"{key!r} is a {SECTION_OF[key]} option and does not apply to {where}")
            raise unknown_key(key, allowed, f" of {where}")


_ = INT_MAX  # re-exported through the package
