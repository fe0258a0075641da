"""Exceptions a user can act on.

Every error the package raises for bad input subclasses :class:`SrhcError`
(itself a :class:`ValueError`), so callers and the CLI can catch them in one place.
Messages name the file or parameter, the bad value and what would be valid. Any other
exception is a bug: the CLI reports it as one (exit 1; the traceback with ``--debug``).
"""

import contextlib
import contextvars
import warnings

__all__ = ["brief", "SrhcError", "ArgumentError", "ModelError", "DomainError", "GridError", "FieldFileError", "SolverError",
           "HeadingResolutionWarning", "heading_warnings", "warn_heading_resolution", "read_toml", "read_number", "check_keys"]


class SrhcError(ValueError):
    """Base class of the package's input and solver errors."""


class ArgumentError(SrhcError):
    """An argument the package cannot use: an unknown name, a count or step out of range, an
    array of the wrong shape, an optional extra that is not installed."""


class ModelError(SrhcError):
    """An invalid model parameter (speed, noise)."""


class DomainError(SrhcError):
    """A domain file or geometry that cannot be used."""


class GridError(SrhcError):
    """A grid resolution that cannot represent the domain."""


class FieldFileError(SrhcError, OSError):
    """A field file that is missing, truncated, corrupted or not a field file."""


class MissionError(SrhcError):
    """A mission file or mission geometry that cannot be flown."""


class SolverError(SrhcError):
    """A linear solve that failed its own checks (residual, maximum principle)."""


class HeadingResolutionWarning(RuntimeWarning):
    """A discretization whose heading resolution is too coarse for its h: the solve goes on, but the
    chain's heading variance is wrong at some nodes (not raised for multigrid coarse levels)."""


# Per thread (a context variable, unlike the warnings module's process-wide filters): a coarse
# level assembled on another thread must not silence the warnings of the grid's own level.
_HEADING_WARNINGS = contextvars.ContextVar("srhc_heading_warnings", default=True)


@contextlib.contextmanager
def heading_warnings(on: bool):
    """Inside, :func:`warn_heading_resolution` warns (``on``) or stays silent, in this thread only."""
    token = _HEADING_WARNINGS.set(bool(on))
    try:
        yield
    finally:
        _HEADING_WARNINGS.reset(token)


def warn_heading_resolution(message: str) -> None:
    """Issue a :class:`HeadingResolutionWarning` for the caller's caller, unless :func:`heading_warnings`
    turned them off in this thread."""
    if _HEADING_WARNINGS.get():
        warnings.warn(message, HeadingResolutionWarning, stacklevel=3)


def one_line(text) -> str:
    """``text`` (an exception, say) on one line: whitespace runs collapsed to one space."""
    return " ".join(str(text).split())


def brief(text, limit: int = 120) -> str:
    """``text`` on one line (whitespace runs collapsed) and at most ``limit`` characters, for messages."""
    one = one_line(text)
    return one if len(one) <= limit else one[: limit - 1] + "…"


def check_keys(table, allowed, where: str, error: type) -> None:
    """Raise ``error`` if ``table`` has a key not in ``allowed``: the message names the key, where
    it is and the valid keys, the closest match first (a typo reads as one)."""
    import difflib

    if not isinstance(table, dict):
        return
    for key in table:
        if key not in allowed:
            close = difflib.get_close_matches(key, list(allowed), n=len(allowed), cutoff=0.0)
            raise error(f"{where}: unknown key {key!r}; valid keys: {', '.join(close)}")


def read_number(table: dict, key: str, where: str, error: type, default=None) -> float:
    """``table[key]`` as a finite float (``default`` when absent), else ``error`` naming ``where`` and the key."""
    import math

    value = table.get(key, default)
    if value is None:
        raise error(f"{where}: missing key '{key}'")
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise error(f"{where}: '{key}' must be a number, got {value!r}") from None
    if not math.isfinite(value):
        raise error(f"{where}: '{key}' must be finite, got {value!r}")
    return value


def read_toml(path, what: str, error: type, hint: str = "") -> dict:
    """Parse a TOML file, raising ``error`` with the file name if it is missing or not TOML.

    ``what`` names the kind of file in the message ("domain file", "mission file", ...);
    ``hint`` is appended to the not-found message (e.g. the built-in names).
    """
    import tomllib
    from pathlib import Path

    path = Path(path)
    if not path.is_file():
        raise error(f"{path}: {what} not found{hint}")
    try:
        return tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise error(f"{path}: not a valid TOML file ({exc})") from None
