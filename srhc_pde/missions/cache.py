"""The field cache: solved fields and best-policy fields on disk, keyed by everything they depend on.

Entries live in ``$SRHC_PDE_CACHE`` (default ``~/.cache/srhc_pde``) as ordinary field files.
A key hashes the domain's geometry, the model, the *resolved* grid (so a change of the default
resolution never reuses an old field), the scheme and :data:`~srhc_pde.numerics.assembly.SCHEME_REVISION`;
the field's metadata records the key's inputs. A damaged entry is solved again and replaced.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
import warnings
from pathlib import Path

from ..core.errors import FieldFileError
from ..core.field import Field

__all__ = ["default_cache_dir", "cache_key", "field_cache_key", "field_cache_path", "cached", "cached_field", "solve_cached"]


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


def cached(path: Path, make, progress=None, what: str = "field") -> Field:
    """The field stored at ``path``, else ``make()`` stored there.

    A damaged entry is solved again and replaced. A cache that cannot be written (read-only, full,
    not a directory) costs a warning, not the result: the solved field is returned unsaved.
    Concurrent writers are safe (each write is a rename of a complete file; the last one wins).
    Temporary files of this entry older than :data:`STALE_TEMPORARY_S` (left by a killed
    process) are removed when it is written.
    """
    if path.is_file():
        try:
            field = Field.load(path)
            if progress:
                progress(f"{what} from cache {path}")
            return field
        except FieldFileError as exc:
            warnings.warn(f"field cache: {exc}; solving again", RuntimeWarning, stacklevel=2)
    field = make()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        _remove_stale_temporaries(path)
        field.save(path)
    except (OSError, FieldFileError) as exc:
        warnings.warn(f"field cache: cannot store {path} ({exc}); continuing without it", RuntimeWarning,
                      stacklevel=2)
    return field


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
