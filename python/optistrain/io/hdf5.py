"""HDF5 files opened, read and written with errors a user can act on.

The HDF5 library reports failures as long multi-line messages (time stamps, file descriptors, buffer
addresses) that do not always name the file, and h5py raises them as OSError, RuntimeError or
ValueError depending on the call. This module turns each into one line that names the file and
says what is wrong: :class:`ResultsFileError` for a file that cannot be read as what it claims to
be (not HDF5, damaged, a checksum mismatch), :class:`ResultsWriteError` for a write that failed
(disk full, I/O error), with the operating system's errno where HDF5 gives one.
"""

from __future__ import annotations

import os
import re

import h5py

__all__ = ["H5_ERRORS", "ResultsFileError", "ResultsWriteError", "errno_of", "hdf5_reason", "open_file"]

# What h5py raises for a failure of the HDF5 library (the type depends on the call).
H5_ERRORS = (OSError, RuntimeError, ValueError, KeyError)

_ERRNO = re.compile(r"errno = (\d+)")
_LAST_PARENTHESES = re.compile(r"\(([^()]*)\)\s*$")


class ResultsFileError(ValueError):
    """A results file that cannot be read: not an HDF5 file, not an optistrain results file, or
    damaged (a checksum mismatch, or a value no results file holds). The message names the file."""


class ResultsWriteError(OSError):
    """Writing a results file failed (disk full, I/O error). Raised at once, so the run stops there;
    every frame stored before it stays readable and resumable. The message names the file, the
    operating system's error and what to do; ``errno`` is set where HDF5 reported one.

    Attributes
    ----------
    track : optistrain.Track or None
        The frames stored before the failure (set by :func:`optistrain.track`).
    """

    track = None

    def __init__(self, message: str, errno: int | None = None, filename=None):
        super().__init__(message)
        self.errno = errno
        self.filename = None if filename is None else os.fspath(filename)

    def __str__(self) -> str:
        return str(self.args[0])


def errno_of(exc: BaseException) -> int | None:
    """The operating system's error number inside an HDF5 error message (``errno = 28``), if any."""
    if isinstance(exc, OSError) and exc.errno:
        return int(exc.errno)
    found = _ERRNO.search(str(exc))
    return int(found.group(1)) if found else None


def hdf5_reason(exc: BaseException) -> str:
    """One line saying why an HDF5 call failed: the OS error where there is one, else the HDF5
    library's own reason (the last parenthesised part of h5py's message)."""
    number = errno_of(exc)
    if number is not None:
        return f"{os.strerror(number)} (errno {number})"
    text = " ".join(str(exc).split())
    found = _LAST_PARENTHESES.search(text)
    return found.group(1) if found else (text or type(exc).__name__)


def open_file(path, mode: str = "r", what: str = "results file") -> h5py.File:
    """``h5py.File(path, mode)`` with one-line errors naming the file.

    Raises
    ------
    FileNotFoundError
        No file at `path` (modes "r" and "r+").
    ResultsFileError
        A folder, or a file that is not HDF5 (or is damaged beyond opening).
    ResultsWriteError
        An operating-system error (permission denied, disk full, I/O error).
    """
    path = os.fspath(path)
    if mode in ("r", "r+") and not os.path.exists(path):
        raise FileNotFoundError(f"no {what} at {path}")
    if os.path.isdir(path):
        raise ResultsFileError(f"{path} is a folder; give the path of a {what} (.h5)")
    try:
        return h5py.File(path, mode)
    except H5_ERRORS as exc:
        number = errno_of(exc)
        if number is not None:
            raise ResultsWriteError(f"{path}: cannot open the {what}: {os.strerror(number)}", number, path) from None
        raise ResultsFileError(f"{path}: not a readable HDF5 file ({hdf5_reason(exc)}); an optistrain {what} is "
                               "written by 'optistrain run' or optistrain.track(..., out=...)") from None
