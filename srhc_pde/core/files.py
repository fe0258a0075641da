"""Writing files safely and checksumming arrays (numpy and the standard library only).

:func:`atomic_write` is how every output file of the package is written: readers never see a
half-written file and a failed write leaves none behind. :func:`array_digest` is the
checksum of field files: SHA-256 over a header and each named array's name, dtype, shape and
bytes, so swapped, retyped or reshaped arrays fail it as well as flipped bits (bundles carry
their own per-record digests, :mod:`srhc_pde.core.bundle`). :func:`read_npy` reads an array member of such a file with its header checked
before any data is read, so a damaged header cannot ask for gigabytes.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import shutil
import tempfile
import warnings
from pathlib import Path

import numpy as np

__all__ = ["atomic_write", "staged_files", "array_digest", "read_npy"]


#: A member is deflated when a sample of it deflates to at most this fraction. 0.75 by
#: measurement: the slalom's fields deflate to 0.82–0.88 at 0.3–0.4 s of CPU a write, which a
#: plan pays beside its solves on 2 cores; closed-loop fields' p to 0.60–0.65 and their rates to
#: 0.02 (still deflated). Was 0.9.
COMPRESS_BELOW = 0.75


def write_npz(path, arrays: dict) -> None:
    """Write ``arrays`` as an ``.npz`` file (what ``numpy.load`` reads), each member compressed
    (deflate, level 1) only where 64 pieces across it compress by a quarter or more
    (:data:`COMPRESS_BELOW`): a solved field's float64 values hardly compress, and deflating them
    cost most of a cache write (measured on the default left leg: 1.2 s with
    ``numpy.savez_compressed``, 28.7 MB of 30)."""
    import zipfile
    import zlib

    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED, compresslevel=1) as zf:
        for name, arr in arrays.items():
            arr = np.ascontiguousarray(arr)
            raw = arr.reshape(-1).view(np.uint8)
            step = max(1, len(raw) // 64)
            sample = b"".join(raw[k:k + 4096].tobytes() for k in range(0, len(raw), step))  # 64 pieces across it
            member = name + ".npy"  # deflated at level 1, the file's default
            if len(zlib.compress(sample, 1)) > COMPRESS_BELOW * len(sample):
                member = zipfile.ZipInfo(member, date_time=(1980, 1, 1, 0, 0, 0))
                member.compress_type = zipfile.ZIP_STORED
            with zf.open(member, "w", force_zip64=True) as fh:
                np.lib.format.write_array(fh, arr, allow_pickle=False)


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


@contextlib.contextmanager
def staged_files(out_dir):
    """A scratch directory beside ``out_dir`` for a set of files that must appear whole or not at
    all: write them there; when the block ends without an error they move into ``out_dir`` (made if
    needed; subfolders kept, files of the same names replaced, nothing else in ``out_dir``
    touched), and on an error the scratch directory is removed and ``out_dir`` is left as it was.

    Yields the scratch directory (a :class:`~pathlib.Path`).
    """
    out = Path(out_dir)
    if not out.parent.is_dir():
        raise FileNotFoundError(f"{out}: its parent directory {out.parent} does not exist")
    stage = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".partial", dir=out.parent))
    try:
        yield stage
        out.mkdir(exist_ok=True)
        for src in sorted(stage.rglob("*")):
            if src.is_file():
                dst = out / src.relative_to(stage)
                dst.parent.mkdir(parents=True, exist_ok=True)
                os.replace(src, dst)
    finally:
        shutil.rmtree(stage, ignore_errors=True)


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


def read_npy(fh, shape: tuple | None = None, max_bytes: int = 1 << 31) -> np.ndarray:
    """The ``.npy`` array in the open binary file ``fh``, refused (``ValueError``) before its data is
    read when the header is not a plain array, claims a shape other than ``shape`` (if given) or
    more than ``max_bytes``, or the data is short."""
    version = np.lib.format.read_magic(fh)
    read_header = {(1, 0): np.lib.format.read_array_header_1_0, (2, 0): np.lib.format.read_array_header_2_0}
    if version not in read_header:
        raise ValueError(f"unsupported .npy format version {version}")
    with warnings.catch_warnings():  # a corrupt header can hold escapes Python's parser warns about
        warnings.simplefilter("ignore", (DeprecationWarning, SyntaxWarning))
        got, fortran, dtype = read_header[version](fh)
    if dtype.hasobject:
        raise ValueError("array of Python objects")
    if shape is not None and tuple(got) != tuple(shape):
        raise ValueError(f"array shape {tuple(got)}, expected {tuple(shape)}")
    n = int(np.prod(got, dtype=np.int64)) * dtype.itemsize if got else dtype.itemsize
    if n > max_bytes:
        raise ValueError(f"array header claims {n} bytes (shape {tuple(got)}), more than the {max_bytes} allowed")
    data = bytearray(n)
    got_bytes = fh.readinto(data)
    if got_bytes != n:
        raise ValueError(f"array data is short: {got_bytes} of {n} bytes")
    return np.frombuffer(data, dtype).reshape(got, order="F" if fortran else "C")
