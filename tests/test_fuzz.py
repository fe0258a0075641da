"""Every reader, fuzzed: the result is a valid object or an SrhcError — never another exception.

Property-based (hypothesis) with a bounded example count so ``make test`` stays quick; the
``slow`` marker runs the same properties with many more examples. Inputs: TOML files mutated from
valid ones (domain, arena, mission, profile), field and bundle files with flipped bits, truncated
or with arrays swapped or retyped, identification logs with random cells, pose datagrams.
"""

import io
import zipfile

import numpy as np
import pytest
from conftest import MESHES
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from srhc_pde import Field, SrhcError
from srhc_pde.arena import load_arena
from srhc_pde.bundle import load_bundle, write_bundle
from srhc_pde.commands import load_profile
from srhc_pde.domain import load_domain
from srhc_pde.identify import read_logs
from srhc_pde.mission import load_mission

QUICK = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
LONG = settings(max_examples=1500, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])

DOMAIN = '''name = "d"
[boundary]
polygon = [[0, 0], [120, 0], [120, 80], [0, 80]]
holes = [[[40, 20], [60, 20], [60, 40], [40, 40]]]
[goal]
center = [100, 60]
radius = 10
'''
ARENA = '''name = "a"
[boundary]
polygon = [[0, 0], [400, 0], [400, 300], [0, 300]]
holes = [[[100, 0], [140, 0], [140, 200], [100, 200]]]
'''
TOKENS = ["[", "]", "=", ",", '"', "\n", "0", "-1", "1e309", "nan", "inf", "[[", "]]", "name", "polygon", "holes",
          "center", "radius", "goal", "boundary", "mesh", "map", "x", "legs", "domain", "pose", "{", "}", "'", "#"]


def mutations(text: str):
    """Random edits of ``text``: delete, insert tokens, replace a number, duplicate a line."""
    lines = text.splitlines(keepends=True)

    @st.composite
    def mutated(draw):
        s = text
        for _ in range(draw(st.integers(1, 4))):
            kind = draw(st.sampled_from(["delete", "insert", "number", "line"]))
            i = draw(st.integers(0, max(0, len(s) - 1)))
            if kind == "delete":
                s = s[:i] + s[i + draw(st.integers(1, 8)):]
            elif kind == "insert":
                s = s[:i] + draw(st.sampled_from(TOKENS)) + s[i:]
            elif kind == "number":
                s = s[:i] + str(draw(st.one_of(st.integers(-10**6, 10**6), st.floats(allow_nan=True)))) + s[i:]
            else:
                s = s + draw(st.sampled_from(lines))
        return s

    return mutated()


def check(load, path):
    """The property: a valid object, or an SrhcError with a one-line message."""
    try:
        return load(path)
    except SrhcError as exc:
        msg = str(exc)
        assert msg and "\n" not in msg.strip(), msg
        return None


def _toml(load):
    def prop(tmp_path, text):
        path = tmp_path / "f.toml"
        path.write_text(text)
        check(load, path)
    return prop


def _both(prop, **strategies):
    """The property with the quick example count, and again behind the slow marker with many more."""
    return QUICK(given(**strategies)(prop)), pytest.mark.slow(LONG(given(**strategies)(prop)))


MISSION = ((MESHES / "wall_course.toml").read_text().replace('profile = "profiles/', f'profile = "{MESHES}/profiles/')
           .replace('domain = "', f'domain = "{MESHES}/'))
test_domain_files, test_domain_files_long = _both(_toml(load_domain), text=mutations(DOMAIN))
test_arena_files, test_arena_files_long = _both(_toml(load_arena), text=mutations(ARENA))
test_profile_files, test_profile_files_long = _both(
    _toml(load_profile), text=mutations((MESHES / "profiles" / "octoroach.toml").read_text()))
test_mission_files, test_mission_files_long = _both(_toml(load_mission), text=mutations(MISSION))


@pytest.fixture(scope="module")
def field_bytes(coarse_fields, tmp_path_factory):
    path = tmp_path_factory.mktemp("fz") / "f.npz"
    coarse_fields["straight"].save(path)
    return path.read_bytes()


@pytest.fixture(scope="module")
def bundle_bytes(coarse_fields, model, tmp_path_factory):
    from srhc_pde.commands import load_profile
    from srhc_pde.geometry import Pose
    from srhc_pde.legs import Leg

    path = tmp_path_factory.mktemp("fz") / "b.npz"
    legs = [Leg(coarse_fields["straight"], Pose(0.0, 0.0, 0.0)), Leg(coarse_fields["left"], Pose(200.0, 0.0, 0.0))]
    write_bundle(path, legs, load_profile("octoroach"), model, (0.0, 0.0, 0.0), 3.0)
    return path.read_bytes()


def damaged(data: bytes):
    @st.composite
    def strat(draw):
        kind = draw(st.sampled_from(["flip", "truncate", "swap", "retype", "garbage"]))
        if kind == "flip":
            b = bytearray(data)
            for _ in range(draw(st.integers(1, 5))):
                i = draw(st.integers(0, len(b) - 1))
                b[i] ^= 1 << draw(st.integers(0, 7))
            return bytes(b)
        if kind == "truncate":
            return data[: draw(st.integers(0, len(data) - 1))]
        if kind == "garbage":
            return draw(st.binary(max_size=2000))
        with zipfile.ZipFile(io.BytesIO(data)) as z:
            arrays = {n[:-4]: np.load(io.BytesIO(z.read(n)), allow_pickle=False) for n in z.namelist()}
        names = sorted(arrays)
        a, b = draw(st.sampled_from(names)), draw(st.sampled_from(names))
        if kind == "swap":
            arrays[a], arrays[b] = arrays[b], arrays[a]
        else:
            arrays[a] = arrays[a].astype(draw(st.sampled_from([np.float32, np.int64, np.uint8, np.float16])))
        out = io.BytesIO()
        np.savez(out, **arrays)
        return out.getvalue()

    return strat()


@pytest.mark.parametrize("which", ["field", "bundle", pytest.param("field-long", marks=pytest.mark.slow),
                                   pytest.param("bundle-long", marks=pytest.mark.slow)])
def test_damaged_npz_files(tmp_path, field_bytes, bundle_bytes, which):
    data = field_bytes if which.startswith("field") else bundle_bytes
    which, long = which.split("-")[0], which.endswith("long")

    @(LONG if long else QUICK)
    @given(blob=damaged(data))
    def run(blob):
        path = tmp_path / "x.npz"
        path.write_bytes(blob)
        if which == "field":
            check(Field.load, path)
        else:
            b = check(load_bundle, path)
            if b is not None:  # fields load late: each is valid or refused
                for leg in b.legs:
                    try:
                        leg.field
                    except SrhcError as exc:
                        assert "\n" not in str(exc).strip()

    run()


@QUICK
@given(rows=st.lists(st.lists(st.one_of(st.text(max_size=6), st.floats(allow_nan=True).map(str),
                                        st.integers(-5, 5).map(str)), min_size=0, max_size=8), max_size=30),
       header=st.sampled_from(["run,t,x,y,theta,command", "run,t,x,y,theta", "t,x,y,theta,command,run", ""]))
def test_identification_logs(tmp_path, rows, header):
    path = tmp_path / "log.csv"
    path.write_text(header + "\n" + "\n".join(",".join(r) for r in rows) + "\n")
    check(read_logs, [path])


@QUICK
@given(line=st.one_of(st.text(max_size=60), st.lists(st.floats(allow_nan=True), max_size=6).map(
    lambda v: ",".join(map(str, v)))))
def test_pose_datagrams(line):
    from srhc_robot.transports import parse_pose

    try:
        t = parse_pose(line)
    except ValueError:
        return
    assert len(t) == 4 and all(isinstance(v, float) for v in t)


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
