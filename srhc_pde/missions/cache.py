"""The field cache: solved fields and best-policy fields on disk, keyed by everything they depend on.

Entries live in ``$SRHC_PDE_CACHE`` (default ``~/.cache/srhc_pde``) as ordinary field files.
A key hashes the domain's geometry, the model, the *resolved* grid (so a change of the default
resolution never reuses an old field), the scheme and :data:`~srhc_pde.numerics.assembly.SCHEME_REVISION`;
the field's metadata records the key's inputs. A damaged entry is solved again and replaced.

The cache can be listed and pruned (:func:`cache_entries`, :func:`prune_cache`; ``srhc-pde cache
list | prune | clear``) and is held to a size: every write of an entry removes the least recently
used others until the cache fits in ``$SRHC_PDE_CACHE_MAX_MB`` (default :data:`DEFAULT_MAX_MB`;
``none`` for no cap). An entry's modification time is its last use: loading it touches it. An
entry being read by another process is never removed under it: readers hold a shared lock on the
file while they read it, and pruning skips an entry it cannot lock exclusively.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import re
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

from ..core.errors import ArgumentError, FieldFileError
from ..core.field import Field

__all__ = ["default_cache_dir", "cache_key", "field_cache_key", "field_cache_path", "cached", "load_cached",
           "cached_field", "solve_cached", "CacheEntry", "cache_entries", "prune_cache", "max_cache_mb", "MAX_MB_VARIABLE",
           "DEFAULT_MAX_MB"]

#: The environment variable that caps the cache's size (MB; ``none``: no cap).
MAX_MB_VARIABLE = "SRHC_PDE_CACHE_MAX_MB"
#: The cap (MB) when :data:`MAX_MB_VARIABLE` is not set: about a hundred fields at the default
#: resolution (a re-planning session solves one per new leg shape, 17 GB for the 400 runs of
#: ``validation/bench_replan.py`` uncapped).
DEFAULT_MAX_MB = 4096.0
#: What the cache names its entries: ``<name>-<16 hex digits>.npz`` (other files are never touched).
ENTRY_NAME = re.compile(r"^.+-[0-9a-f]{16}\.npz$")


#: Age (s) after which a temporary file beside a cache entry is a killed writer's leftover.
STALE_TEMPORARY_S = 3600.0


def default_cache_dir() -> Path:
    """``$SRHC_PDE_CACHE``, else ``~/.cache/srhc_pde``."""
    return Path(os.environ.get("SRHC_PDE_CACHE", Path.home() / ".cache" / "srhc_pde"))


def cache_key(parts) -> str:
    return hashlib.sha256(json.dumps(parts, sort_keys=True, default=float).encode()).hexdigest()[:16]


def field_cache_key(domain, model, grid, scheme: str) -> str:
    """Cache key of a field: geometry, model, the resolved grid, scheme and scheme revision."""
    from ..numerics.assembly import SCHEME_REVISION

    return cache_key([domain.digest(), model.describe(), grid.describe(), scheme, SCHEME_REVISION])


def cached(path: Path, make, progress=None, what: str = "field", writer=None) -> Field:
    """The field stored at ``path``, else ``make()`` stored there.

    A damaged entry is solved again and replaced. A cache that cannot be written (read-only, full,
    not a directory) costs a warning, not the result: the solved field is returned unsaved.
    Concurrent writers are safe (each write is a rename of a complete file; the last one wins).
    Temporary files of this entry older than :data:`STALE_TEMPORARY_S` (left by a killed
    process) are removed when it is written. With ``writer`` (an executor) the entry is written
    there, so that the caller goes on while it is compressed (the caller waits for the executor).
    """
    limit = max_cache_mb()  # a bad $SRHC_PDE_CACHE_MAX_MB is refused before any work
    if path.is_file():
        field = load_cached(path)  # None: pruned by another process since the check, or damaged
        if field is not None:
            if progress:
                progress(f"{what} from cache {path}")
            return field
    field = make()
    if writer is None:
        _store(path, field, limit)
    else:
        writer.submit(_store, path, field, limit)
    return field


def _store(path: Path, field: Field, limit) -> None:
    """Write a cache entry (a warning, not an error, when the cache cannot be written)."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        _remove_stale_temporaries(path)
        field.save(path)
        if limit is not None:
            prune_cache(path.parent, max_mb=limit, keep=path)
    except (OSError, FieldFileError) as exc:
        warnings.warn(f"field cache: cannot store {path} ({exc}); continuing without it", RuntimeWarning,
                      stacklevel=3)


def max_cache_mb() -> float | None:
    """The cap from ``$SRHC_PDE_CACHE_MAX_MB`` (MB): :data:`DEFAULT_MAX_MB` when it is not set,
    None (no cap) when it is ``none``.

    Raises
    ------
    ArgumentError
        A value that is neither a number >= 0 nor ``none``.
    """
    text = os.environ.get(MAX_MB_VARIABLE, "").strip()
    if not text:
        return DEFAULT_MAX_MB
    if text.lower() == "none":
        return None
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value >= 0):
        raise ArgumentError(f"{MAX_MB_VARIABLE}={text!r}: the field cache's size cap must be a number of MB >= 0, "
                            "or none for no cap")
    return value


@contextlib.contextmanager
def _locked(path: Path, exclusive: bool):
    """Hold a lock on ``path`` (shared: a reader; exclusive and not waiting: a remover). Yields
    whether it was had; where file locks do not exist it always is."""
    try:
        import fcntl
    except ImportError:  # not POSIX: no locks, removal goes by age and size alone
        yield True
        return
    with open(path, "rb") as fh:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB if exclusive else fcntl.LOCK_SH)
        except BlockingIOError:
            yield False
            return
        yield True


def load_cached(path: Path) -> Field | None:
    """The field stored at ``path``, or None when there is none or it is damaged (with a warning)."""
    try:
        return _load_entry(path)
    except FileNotFoundError:
        return None
    except FieldFileError as exc:
        warnings.warn(f"field cache: {exc}; solving again", RuntimeWarning, stacklevel=2)
        return None


def _load_entry(path: Path) -> Field:
    """Read a cache entry under a shared lock, and mark it used (its modification time)."""
    with _locked(path, exclusive=False):
        field = Field.load(path)
    with contextlib.suppress(OSError):
        os.utime(path)
    return field


@dataclass(frozen=True)
class CacheEntry:
    """A field in the cache: its file, size (bytes) and last use (epoch seconds)."""

    path: Path
    size: int
    last_used: float


def cache_entries(cache_dir=None) -> list[CacheEntry]:
    """The cache's entries, least recently used first (files the cache did not name are left out)."""
    cache = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    out = []
    for p in cache.glob("*.npz") if cache.is_dir() else ():
        if ENTRY_NAME.match(p.name):
            with contextlib.suppress(OSError):
                st = p.stat()
                out.append(CacheEntry(p, st.st_size, st.st_mtime))
    return sorted(out, key=lambda e: (e.last_used, e.path.name))


def prune_cache(cache_dir=None, older_than_days: float | None = None, max_mb: float | None = None,
                everything: bool = False, keep: Path | None = None) -> tuple[list[CacheEntry], list[CacheEntry]]:
    """Remove cache entries: those unused for ``older_than_days``, then the least recently used
    until the rest fit in ``max_mb``; with ``everything``, all. ``keep`` is never removed, nor an
    entry another process is reading. Returns ``(removed, in_use)``: the entries removed, and
    those that would have been but were being read."""
    for name, value in (("older_than_days", older_than_days), ("max_mb", max_mb)):
        if value is not None and not (math.isfinite(value) and value >= 0):
            raise ArgumentError(f"cache prune: {name} must be a number >= 0, got {value!r}")
    entries = cache_entries(cache_dir)
    total = sum(e.size for e in entries)
    cutoff = None if older_than_days is None else time.time() - 86400.0 * older_than_days
    removed, in_use = [], []
    for e in entries:  # least recently used first
        too_old = cutoff is not None and e.last_used < cutoff
        too_big = max_mb is not None and total > max_mb * 1e6
        if not (everything or too_old or too_big) or (keep is not None and e.path == Path(keep)):
            continue
        try:
            with _locked(e.path, exclusive=True) as free:
                if not free:
                    in_use.append(e)
                    continue
                e.path.unlink()
        except FileNotFoundError:
            pass  # removed by another process meanwhile
        total -= e.size
        removed.append(e)
    return removed, in_use


def _remove_stale_temporaries(path: Path) -> None:
    """Delete the temporary files :func:`~srhc_pde.core.files.atomic_write` left for ``path`` in a process
    that was killed (older than :data:`STALE_TEMPORARY_S`; a live writer's is younger)."""
    cutoff = time.time() - STALE_TEMPORARY_S
    for tmp in path.parent.glob(f".{path.name}.*{path.suffix}"):
        try:
            if tmp.stat().st_mtime < cutoff:
                tmp.unlink()
        except OSError:
            pass  # gone already, or not ours to remove


def field_cache_path(domain, model, h=None, n_theta=None, cache_dir=None) -> Path:
    """Where the cache keeps the field of ``domain`` at the given (or default) resolution."""
    from ..numerics.fieldsolve import DEFAULT_SCHEME, make_grid

    grid = make_grid(domain, h, n_theta)
    cache = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    return cache / f"{domain.name}-{field_cache_key(domain, model, grid, DEFAULT_SCHEME)}.npz"


def solve_cached(domain, model, h=None, n_theta=None, progress=None) -> Field:
    """Solve the field as the cache stores it (default scheme, key and revision in its metadata)."""
    from ..numerics.assembly import SCHEME_REVISION
    from ..numerics.fieldsolve import DEFAULT_SCHEME, make_grid, solve_field

    grid = make_grid(domain, h, n_theta)
    field = solve_field(domain, model, grid.h, grid.n_theta, progress=progress)
    field.meta.update(cache_key=field_cache_key(domain, model, grid, DEFAULT_SCHEME), scheme_revision=SCHEME_REVISION)
    return field


def cached_field(domain, model, h=None, n_theta=None, cache_dir=None, progress=None) -> Field:
    """The field of ``domain`` at the given (or default) resolution, from the cache or solved and stored."""
    return cached(field_cache_path(domain, model, h, n_theta, cache_dir),
                  lambda: solve_cached(domain, model, h, n_theta, progress), progress, domain.name)
