"""Field files and VTK export: round-trips and refusals."""

import json
import zipfile

import meshio
import numpy as np
import pytest

import srhc_pde
from srhc_pde import Field, FieldFileError


def test_round_trip(tmp_path, coarse_fields, rng):
    f = coarse_fields["left"]
    path = f.save(tmp_path / "left.npz")
    g = Field.load(path)
    assert g.g.dtype == np.float64 and g.labels.dtype == f.labels.dtype
    assert np.array_equal(g.g, f.g) and np.array_equal(g.omega_nodes, f.omega_nodes)
    assert g.grid == f.grid and g.domain.digest() == f.domain.digest()
    assert g.meta["scheme"] == f.meta["scheme"] and g.meta["model"] == {"v": 20.0, "sigma": 0.25}
    assert g.stats["iterations"] == f.stats["iterations"]
    assert g.meta["package_version"] == srhc_pde.__version__
    q = np.column_stack([rng.uniform(-30, 150, 50), rng.uniform(-50, 180, 50), rng.uniform(-7, 7, 50)])
    assert np.array_equal(g.probability(q), f.probability(q))
    assert [p.name for p in tmp_path.iterdir()] == ["left.npz"], "no temporary files left behind"


def test_truncated_file(tmp_path, coarse_fields):
    path = coarse_fields["straight"].save(tmp_path / "f.npz")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(FieldFileError, match="f.npz"):
        Field.load(path)


def test_corrupted_array(tmp_path, coarse_fields):
    f = coarse_fields["straight"]
    path = tmp_path / "f.npz"
    f.save(path)
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["g"] = arrays["g"].copy()
    arrays["g"][3, 3, 3] += 0.01
    np.savez(path, **arrays)
    with pytest.raises(FieldFileError, match="checksum"):
        Field.load(path)


def test_foreign_files(tmp_path):
    np.savez(tmp_path / "other.npz", x=np.arange(3))
    with pytest.raises(FieldFileError, match="not a srhc-pde field file"):
        Field.load(tmp_path / "other.npz")
    (tmp_path / "text.npz").write_text("hello")
    with pytest.raises(FieldFileError, match="text.npz"):
        Field.load(tmp_path / "text.npz")
    with pytest.raises(FieldFileError, match="not found"):
        Field.load(tmp_path / "missing.npz")
    meta = np.frombuffer(json.dumps({"format": "something-else"}).encode(), dtype=np.uint8)
    np.savez(tmp_path / "meta.npz", g=np.zeros(1), omega=np.zeros(1), labels=np.zeros(1), meta=meta)
    with pytest.raises(FieldFileError, match="format 'something-else'"):
        Field.load(tmp_path / "meta.npz")


def test_no_pickle_in_file(tmp_path, coarse_fields):
    path = coarse_fields["straight"].save(tmp_path / "f.npz")
    with zipfile.ZipFile(path) as z:
        for name in z.namelist():
            header = z.read(name)[:128]
            assert b"'descr': '|O'" not in header and b"<O" not in header


def test_vtk_round_trip(tmp_path, coarse_fields):
    f = coarse_fields["straight"]
    out = srhc_pde.export_vtk(f, tmp_path / "f.vtu")
    m = meshio.read(out)
    gr = f.grid
    assert len(m.points) == gr.nx * gr.ny * (gr.n_theta + 1)
    g = m.point_data["g"].reshape(gr.nx, gr.ny, gr.n_theta + 1)
    assert np.allclose(g[..., :-1], f.g) and np.allclose(g[..., -1], f.g[..., 0])
    om = m.point_data["omega"].reshape(gr.nx, gr.ny, gr.n_theta + 1)
    assert np.allclose(om[..., :-1], f.omega_nodes)
    assert m.cells_dict["hexahedron"].shape == ((gr.nx - 1) * (gr.ny - 1) * gr.n_theta, 8)


def test_written_files_get_ordinary_permissions(tmp_path, coarse_fields):
    """Atomic writes go through a private temporary file, but the result is as readable as any file
    the user writes (0666 less the umask), not 0600."""
    import os
    import stat

    umask = os.umask(0o022)
    try:
        path = coarse_fields["straight"].save(tmp_path / "f.npz")
        assert stat.S_IMODE(path.stat().st_mode) == 0o644
    finally:
        os.umask(umask)


def test_corrupt_npy_header_is_refused_without_warnings():
    """A header whose text holds an invalid escape (found by the long fuzz run) is refused with
    ValueError, and Python's parser does not warn on the way."""
    import io
    import warnings

    from srhc_pde.core.files import read_npy

    buf = io.BytesIO()
    np.lib.format.write_array(buf, np.zeros(3))
    raw = buf.getvalue()
    n = int.from_bytes(raw[8:10], "little")
    header = raw[10:10 + n].replace(b"'descr': '<f8'", b"'descr': '\\p8'")
    header = (header + b" " * n)[:n - 1] + b"\n"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ValueError, match="dtype"):
            read_npy(io.BytesIO(raw[:10] + header + raw[10 + n:]))


def test_npz_members_are_deflated_only_where_that_pays(tmp_path):
    import zipfile

    from srhc_pde.core.files import write_npz

    rng = np.random.default_rng(0)
    fifth, half = rng.random(300_000), rng.random(300_000)
    fifth[::5] = 0.0  # deflates to about 0.8: not worth its CPU (COMPRESS_BELOW)
    half[::2] = 0.0  # to about 0.5
    arrays = {"noise": rng.random(300_000), "fifth": fifth, "half": half, "labels": np.zeros((500, 400), np.int8),
              "empty": np.zeros(0)}
    write_npz(tmp_path / "a.npz", arrays)
    with zipfile.ZipFile(tmp_path / "a.npz") as zf:
        kinds = {i.filename: i.compress_type for i in zf.infolist()}
    assert kinds["noise.npy"] == kinds["fifth.npy"] == zipfile.ZIP_STORED
    assert kinds["half.npy"] == kinds["labels.npy"] == zipfile.ZIP_DEFLATED
    with np.load(tmp_path / "a.npz", allow_pickle=False) as got:
        for k, v in arrays.items():
            assert np.array_equal(got[k], v) and got[k].dtype == v.dtype
