"""Base-image update policies (method.md §6, the paper's §3.3): when the frame just measured
becomes the base image of the frames after it.

Each policy is a small object with one method, ``update(t, base_index, moved, quality, base_quality)``:
``moved`` is the largest displacement of a valid point since the base (px, or mm with a scale;
``None`` when no point is valid), ``quality`` the frame's median CSM and ``base_quality`` that of
the first frame matched against the base. :func:`policy_for` builds the one a setting names.
"""

from __future__ import annotations

from dataclasses import dataclass

from ...settings import TrackSettings

__all__ = ["Auto", "Displacement", "Every", "First", "Previous", "policy_for"]


@dataclass(frozen=True)
class First:
    """Every frame against frame 0."""

    def update(self, t, base_index, moved, quality, base_quality) -> bool:
        return False


@dataclass(frozen=True)
class Previous:
    """Every frame against the one before it (chaining: errors add up frame by frame)."""

    def update(self, t, base_index, moved, quality, base_quality) -> bool:
        return True


@dataclass(frozen=True)
class Every:
    """A new base every `frames` frames (the paper's periodic update)."""

    frames: int

    def update(self, t, base_index, moved, quality, base_quality) -> bool:
        return t - base_index >= self.frames


@dataclass(frozen=True)
class Displacement:
    """A new base when some valid point has moved `limit` since the base (the paper's threshold)."""

    limit: float

    def update(self, t, base_index, moved, quality, base_quality) -> bool:
        return moved is not None and moved >= self.limit


@dataclass(frozen=True)
class Auto:
    """A new base when the matching quality falls below `min_quality` times its value on the base's
    first frame, or (when `limit` is set) when some point has moved `limit` since the base."""

    min_quality: float
    limit: float | None = None

    def update(self, t, base_index, moved, quality, base_quality) -> bool:
        far = self.limit is not None and moved is not None and moved >= self.limit
        return bool(far or quality < self.min_quality * base_quality)


def policy_for(t: TrackSettings):
    """The policy that ``t.update`` names (an integer N means every N frames)."""
    if isinstance(t.update, int):
        return Every(t.update)
    return {"first": lambda: First(), "previous": lambda: Previous(), "every": lambda: Every(t.every),
            "displacement": lambda: Displacement(t.max_displacement),
            "auto": lambda: Auto(t.min_quality, t.max_displacement)}[t.update]()
