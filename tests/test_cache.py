"""The field cache: keys, damaged entries, killed writers, two processes on one entry."""


import os
import time

import numpy as np
import pytest

from srhc_pde.core.errors import SrhcError


def test_field_cache_is_keyed_by_scheme_revision_and_resolved_grid(tmp_path, monkeypatch, domains, model):
    from srhc_pde.missions import cache
    from srhc_pde.numerics import assembly as operator
    from srhc_pde.numerics import fieldsolve as pipeline

    first = cache.cached_field(domains["straight"], model, h=4.0, n_theta=16, cache_dir=tmp_path)
    again = cache.cached_field(domains["straight"], model, h=4.0, n_theta=16, cache_dir=tmp_path)
    assert np.array_equal(first.g, again.g) and len(list(tmp_path.glob("*.npz"))) == 1
    assert again.meta["scheme_revision"] == operator.SCHEME_REVISION and again.meta["cache_key"] in str(
        list(tmp_path.glob("*.npz"))[0])
    monkeypatch.setattr(operator, "SCHEME_REVISION", operator.SCHEME_REVISION + 1)
    cache.cached_field(domains["straight"], model, h=4.0, n_theta=16, cache_dir=tmp_path)
    assert len(list(tmp_path.glob("*.npz"))) == 2  # solved again, not loaded from the old revision
    # a mission without [resolution] (h, n_theta None) keys on the default it resolves to
    monkeypatch.setattr(pipeline, "DEFAULT_H", 5.0)
    monkeypatch.setattr(pipeline, "DEFAULT_N_THETA", 8)
    a = cache.cached_field(domains["straight"], model, cache_dir=tmp_path)
    monkeypatch.setattr(pipeline, "DEFAULT_H", 4.0)
    b = cache.cached_field(domains["straight"], model, cache_dir=tmp_path)
    assert (a.grid.h, b.grid.h) == (5.0, 4.0) and a.meta["cache_key"] != b.meta["cache_key"]
    assert len(list(tmp_path.glob("*.npz"))) == 4


def test_cache_faults_give_a_correct_field_and_a_warning(tmp_path, domains, model):
    """A corrupted entry is solved again; a cache that cannot be written still gives the field."""
    from srhc_pde.missions.cache import cached_field, field_cache_path

    d = domains["straight"]
    good = cached_field(d, model, h=4.0, n_theta=16, cache_dir=tmp_path / "c")
    entry = field_cache_path(d, model, 4.0, 16, tmp_path / "c")
    entry.write_bytes(entry.read_bytes()[:1000])  # a process killed mid-copy, a bad disk
    with pytest.warns(RuntimeWarning, match="solving again"):
        again = cached_field(d, model, h=4.0, n_theta=16, cache_dir=tmp_path / "c")
    assert np.array_equal(again.g, good.g)
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    with pytest.warns(RuntimeWarning, match="continuing without it"):
        unsaved = cached_field(d, model, h=4.0, n_theta=16, cache_dir=blocker / "cache")
    assert np.array_equal(unsaved.g, good.g)


def test_cache_removes_a_killed_writers_leftovers_only(tmp_path, domains, model):
    """A temporary file of the entry older than an hour (a writer killed before its rename) is
    removed when the entry is written; a younger one (a live writer's) stays."""
    import os
    import time

    from srhc_pde.missions.cache import cached_field, field_cache_path

    d = domains["straight"]
    entry = field_cache_path(d, model, 4.0, 16, tmp_path)
    tmp_path.mkdir(exist_ok=True)
    old, young = (tmp_path / f".{entry.name}.{tag}.npz" for tag in ("killed", "live"))
    old.write_bytes(b"partial")
    young.write_bytes(b"partial")
    os.utime(old, (time.time() - 7200, time.time() - 7200))
    cached_field(d, model, h=4.0, n_theta=16, cache_dir=tmp_path)
    assert entry.is_file() and not old.exists() and young.exists()


def test_two_processes_filling_one_cache_entry(tmp_path, domains, model):
    """Two processes solving the same entry at once both get the field a clean solve gives, and
    the entry they leave loads as that field."""
    import hashlib
    import subprocess
    import sys

    from srhc_pde.core.field import Field
    from srhc_pde.missions.cache import cached_field, field_cache_path

    code = ("import sys, hashlib\nfrom srhc_pde.missions.cache import cached_field\nfrom srhc_pde.formats.domainfile import load_domain\n"
            "from srhc_pde.core.model import DubinsModel\n"
            "f = cached_field(load_domain('straight'), DubinsModel(v=20.0, sigma=0.25), h=4.0, n_theta=16, "
            "cache_dir=sys.argv[1])\nprint(hashlib.sha256(f.g.tobytes()).hexdigest())\n")
    procs = [subprocess.Popen([sys.executable, "-c", code, str(tmp_path / "c")], stdout=subprocess.PIPE, text=True)
             for _ in range(2)]
    digests = [p.communicate(timeout=300)[0].strip() for p in procs]
    ref = cached_field(domains["straight"], model, h=4.0, n_theta=16, cache_dir=tmp_path / "ref")
    entry = Field.load(field_cache_path(domains["straight"], model, 4.0, 16, tmp_path / "c"))
    assert digests[0] == digests[1] == hashlib.sha256(entry.g.tobytes()).hexdigest()
    assert np.allclose(entry.g, ref.g, rtol=0, atol=1e-9)  # BLAS threading may differ between processes
    assert [p.name for p in (tmp_path / "c").iterdir()] == [f"{entry.domain.name}-{entry.meta['cache_key']}.npz"]


def _entries(tmp_path, domains, model, n=3):
    """``n`` small entries, the first the least recently used (a day apart)."""
    from srhc_pde.missions.cache import CacheEntry, cached_field, field_cache_path

    now, out = time.time(), []
    for k, h in enumerate((8.0, 6.0, 5.0)[:n]):  # h = 8 mm first: the oldest
        cached_field(domains["straight"], model, h=h, n_theta=8, cache_dir=tmp_path)
        path = field_cache_path(domains["straight"], model, h, 8, tmp_path)
        os.utime(path, (now - 86400 * (n - k), now - 86400 * (n - k)))
        out.append(CacheEntry(path, path.stat().st_size, path.stat().st_mtime))
    return out


def test_cache_entries_prune_and_clear(tmp_path, domains, model):
    from srhc_pde.missions.cache import cache_entries, cached_field, prune_cache

    first, second, third = _entries(tmp_path, domains, model)
    (tmp_path / "notes.npz").write_bytes(b"mine")  # not an entry's name: never listed, never removed
    assert [e.path for e in cache_entries(tmp_path)] == [first.path, second.path, third.path]
    cached_field(domains["straight"], model, h=8.0, n_theta=8, cache_dir=tmp_path)  # a use: now the most recent
    assert [e.path for e in cache_entries(tmp_path)][-1] == first.path
    removed, _ = prune_cache(tmp_path, older_than_days=1.5)  # second was used two days ago
    assert [e.path for e in removed] == [second.path]
    keep_mb = (first.size + 1) / 1e6
    removed, _ = prune_cache(tmp_path, max_mb=keep_mb)  # least recently used go first: third, not first
    assert [e.path for e in removed] == [third.path] and [e.path for e in cache_entries(tmp_path)] == [first.path]
    removed, _ = prune_cache(tmp_path, everything=True)
    assert [e.path for e in removed] == [first.path] and cache_entries(tmp_path) == []
    assert (tmp_path / "notes.npz").read_bytes() == b"mine"
    with pytest.raises(SrhcError, match="max_mb must be a number >= 0"):
        prune_cache(tmp_path, max_mb=-1)


def test_an_entry_being_read_is_never_removed(tmp_path, domains, model):
    import fcntl

    from srhc_pde.missions.cache import prune_cache

    first, second, third = _entries(tmp_path, domains, model)
    with open(first.path, "rb") as reader:  # as a reader in another process holds it
        fcntl.flock(reader, fcntl.LOCK_SH)
        removed, in_use = prune_cache(tmp_path, everything=True)
    assert [e.path for e in in_use] == [first.path] and first.path.is_file()
    assert {e.path for e in removed} == {second.path, third.path}


def test_the_size_cap_is_enforced_when_an_entry_is_written(tmp_path, monkeypatch, domains, model):
    from srhc_pde.missions.cache import cache_entries, cached_field

    first, second, third = _entries(tmp_path, domains, model)
    monkeypatch.setenv("SRHC_PDE_CACHE_MAX_MB", f"{(second.size + third.size + 1) / 1e6}")
    cached_field(domains["left"], model, h=8.0, n_theta=8, cache_dir=tmp_path)  # a new entry: over the cap
    left = cache_entries(tmp_path)
    assert left[-1].path.name.startswith("left-") and first.path not in [e.path for e in left]
    assert sum(e.size for e in left) <= second.size + third.size + 1
    monkeypatch.setenv("SRHC_PDE_CACHE_MAX_MB", "lots")
    with pytest.raises(SrhcError, match="SRHC_PDE_CACHE_MAX_MB='lots'"):
        cached_field(domains["left"], model, h=8.0, n_theta=8, cache_dir=tmp_path)


def test_the_cache_is_capped_by_default_and_none_lifts_the_cap(tmp_path, monkeypatch, capsys):
    from srhc_pde.cli import main
    from srhc_pde.missions.cache import DEFAULT_MAX_MB, max_cache_mb

    monkeypatch.delenv("SRHC_PDE_CACHE_MAX_MB", raising=False)
    assert max_cache_mb() == DEFAULT_MAX_MB > 0
    assert main(["cache", "list", "--cache", str(tmp_path)]) == 0
    assert f"capped at {DEFAULT_MAX_MB:g} MB by default" in capsys.readouterr().out
    monkeypatch.setenv("SRHC_PDE_CACHE_MAX_MB", " None ")
    assert max_cache_mb() is None
    assert main(["cache", "list", "--cache", str(tmp_path)]) == 0
    assert "no cap" in capsys.readouterr().out
    monkeypatch.setenv("SRHC_PDE_CACHE_MAX_MB", "250")
    assert max_cache_mb() == 250.0


def test_cache_cli(tmp_path, domains, model, capsys, monkeypatch):
    from srhc_pde.cli import main

    _entries(tmp_path, domains, model)
    assert main(["cache", "list", "--cache", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert out.count("days ago") == 3 and "3 entries" in out
    assert main(["cache", "prune", "--cache", str(tmp_path)]) == 2
    assert "say what to remove" in capsys.readouterr().err
    assert main(["cache", "prune", "--older-than", "2.5", "--cache", str(tmp_path)]) == 0
    assert "removed 1 entries" in capsys.readouterr().out
    assert main(["cache", "clear", "--cache", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "removed 2 entries" in out and "0 left (0.0 MB)" in out
    monkeypatch.setenv("SRHC_PDE_CACHE_MAX_MB", "-3")
    assert main(["cache", "list", "--cache", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "must be a number of MB >= 0" in err

