"""The settings model (layer 0: pure Python, imports nothing else of optistrain).

:class:`Settings` holds every option once, in the sections :class:`MatchSettings`,
:class:`RefineSettings`, :class:`TrackSettings` and :class:`RunSettings`; ``Settings.default()`` is
the best measured choice and ``Settings.paper()`` the paper's method exactly.
"""

from .model import (OPTION, OPTIONS, SEARCH_PAIR, SEARCH_TRACK, SECTION_OF, SECTIONS, MatchSettings, RefineSettings, RunSettings, Settings,
                    TrackSettings, check_section_keys, with_overrides)
from .options import INT_MAX, Option, SettingsError, unknown_key

__all__ = ["INT_MAX", "OPTION", "OPTIONS", "SEARCH_PAIR", "SEARCH_TRACK", "SECTIONS", "SECTION_OF", "MatchSettings", "Option", "RefineSettings",
           "RunSettings", "Settings", "SettingsError", "TrackSettings", "check_section_keys", "unknown_key", "with_overrides"]
