"""Every reader, fuzzed: the result is a valid object or an SrhcError — never another exception.

Property-based (hypothesis) with a bounded example count so ``make test`` stays quick; the
``slow`` marker runs the same properties with many more examples. The readers and their input
strategies (mutated TOML and YAML, damaged meshes, images, field and bundle files, random logs
and datagrams) live in ``tests/fuzzing.py``, shared with ``validation/robustness.py``.
"""

import io
import zipfile

import numpy as np
import pytest
from validation.fuzzing import READERS, field_and_bundle_bytes, one_line, readers
from hypothesis import HealthCheck, given, settings

from srhc_pde import Field, SrhcError
from srhc_pde.core.bundle import load_bundle

QUICK = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
LONG = settings(max_examples=1500, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


@pytest.fixture(scope="module")
def file_bytes(coarse_fields, model, tmp_path_factory):
    return field_and_bundle_bytes(tmp_path_factory.mktemp("fz"), coarse_fields, model)


@pytest.fixture(scope="module")
def all_readers(file_bytes, tmp_path_factory):
    return readers(*file_bytes, tmp_path_factory.mktemp("lab"))


@pytest.fixture(scope="module")
def field_bytes(file_bytes):
    return file_bytes[0]


@pytest.fixture(scope="module")
def bundle_bytes(file_bytes):
    return file_bytes[1]


@pytest.mark.parametrize("name", [*READERS, *(pytest.param(f"{n}, long", marks=pytest.mark.slow) for n in READERS)])
def test_reader(name, all_readers, tmp_path):
    """The property: a valid object, or a clean refusal with a one-line message."""
    long = name.endswith(", long")
    assert set(all_readers) == set(READERS)
    strategy, read = all_readers[name.removesuffix(", long")]

    @(LONG if long else QUICK)
    @given(x=strategy)
    def run(x):
        out = read(tmp_path, x)
        if isinstance(out, Exception):
            assert one_line(out), str(out)

    run()


def _npz(arrays: dict, raw: dict | None = None) -> bytes:
    """An uncompressed .npz of ``arrays`` plus members given as raw .npy bytes."""
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w") as z:
        for name, a in arrays.items():
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.asarray(a), allow_pickle=False)
            z.writestr(f"{name}.npy", buf.getvalue())
        for name, data in (raw or {}).items():
            z.writestr(f"{name}.npy", data)
    return out.getvalue()


def _claiming(shape, descr="<f8") -> bytes:
    """An .npy header claiming ``shape`` followed by a few bytes of data."""
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": descr, "fortran_order": False, "shape": shape})
    return buf.getvalue() + bytes(100)


def _members(data: bytes) -> dict:
    with zipfile.ZipFile(io.BytesIO(data)) as z:
        return {n[:-4]: np.load(io.BytesIO(z.read(n)), allow_pickle=False) for n in z.namelist()}


def test_huge_claims_are_refused_before_allocation(tmp_path, field_bytes, bundle_bytes):
    """A header claiming 10⁹ values, a grid of 10¹² nodes, an LZMA stream of 1 GB of zeros: each
    is an SrhcError, and loading allocates under 20 MB (traced)."""
    import hashlib
    import json
    import lzma
    import tracemalloc

    field = _members(field_bytes)
    meta = json.loads(field["meta"].tobytes())
    huge_grid = {**meta, "grid": {**meta["grid"], "nx": 10**6, "ny": 10**6}}
    cases = {
        "g claims 1e9": _npz({k: v for k, v in field.items() if k != "g"}, {"g": _claiming((10**9,))}),
        "grid claims 1e12": _npz({**field, "meta": np.frombuffer(json.dumps(huge_grid).encode(), np.uint8)}),
        "meta claims 1e9": _npz({k: v for k, v in field.items() if k != "meta"}, {"meta": _claiming((10**9,), "|u1")}),
    }
    bomb = np.frombuffer(lzma.compress(bytes(10**9), preset=0), np.uint8)
    b = _members(bundle_bytes)
    manifest = json.loads(b["manifest"].tobytes())
    manifest["fields"][0]["digests"]["field0_omega"] = hashlib.sha256(
        str(bomb.dtype).encode() + str(bomb.shape).encode() + bomb.tobytes()).hexdigest()
    mbytes = json.dumps(manifest).encode()
    bombed = {**b, "field0_omega": bomb, "manifest": np.frombuffer(mbytes, np.uint8),
              "checksum": np.frombuffer(hashlib.sha256(mbytes).digest(), np.uint8)}
    cases["bundle LZMA bomb"] = _npz(bombed)
    cases["bundle manifest claims 1e9"] = _npz({k: v for k, v in b.items() if k != "manifest"},
                                               {"manifest": _claiming((10**9,), "|u1")})
    for what, data in cases.items():
        path = tmp_path / "x.npz"
        path.write_bytes(data)
        tracemalloc.start()
        with pytest.raises(SrhcError) as err:
            if what.startswith("bundle"):
                load_bundle(path).legs[0].field
            else:
                Field.load(path)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        assert peak < 20e6, (what, peak)
        assert "\n" not in str(err.value).strip(), what
