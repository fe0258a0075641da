"""Writing files safely and checksumming arrays (numpy and the standard library only).

:func:`atomic_write` is how every output file of the package is written: readers never see a
half-written file and a failed write leaves none behind. :func:`array_digest` is the one
checksum of field files and controller bundles: SHA-256 over a header and each named array's
name, dtype, shape and bytes, so swapped, retyped or reshaped arrays fail it as well as
flipped bits.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path

import numpy as np

__all__ = ["atomic_write", "array_digest"]


def atomic_write(path, write) -> None:
    """Call ``write(tmp_path)`` for a temporary file beside ``path`` (same suffix), then rename it.

    The file gets the permissions of a plain ``open(path, "w")`` (0666 less the umask), not the
    temporary file's private 0600.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=path.suffix or ".tmp")
    os.close(fd)
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        write(Path(tmp))
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def array_digest(header: bytes, arrays: dict) -> bytes:
    """SHA-256 of ``header`` and the arrays of ``arrays`` (by sorted name: name, dtype, shape, bytes)."""
    h = hashlib.sha256(header)
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(name.encode())
        h.update(str(a.dtype).encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.digest()
