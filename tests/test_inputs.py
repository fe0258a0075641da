"""Every input kind recognised and described (``srhc-pde check``, ``srhc-pde info``), and the CLI
of the robot's numpy-only install."""

import subprocess
import sys
import textwrap

import numpy as np
import pytest
from conftest import MESHES, ROOT

from srhc_pde.cli import build_parser, main
from srhc_pde.inputs import FileKindError, describe, recognise
from srhc_pde.missions.mission import relocated_mission_text
from validation.arenas import write_room_map, write_slalom


@pytest.fixture(scope="module")
def files(tmp_path_factory, coarse_fields):
    d = tmp_path_factory.mktemp("inputs")
    field = coarse_fields["left"].save(d / "left.npz")
    bundle = d / "wc.npz"
    (d / "wc.toml").write_text(relocated_mission_text("wall_course", resolution=(4.0, 16)))
    assert main(["export", str(d / "wc.toml"), "-o", str(bundle), "--cache", str(d / "cache")]) == 0
    room = write_room_map(d)
    return {"domain": MESHES / "left.toml", "arena": write_slalom(d), "map_arena": room,
            "map": room.with_suffix(".yaml"), "mission": d / "wc.toml", "profile": MESHES / "profiles" / "octoroach.toml",
            "field": field, "bundle": bundle, "dir": d}


@pytest.mark.parametrize("key,kind", [("domain", "domain"), ("arena", "arena"), ("map_arena", "arena"),
                                      ("map", "arena"), ("mission", "mission"), ("profile", "profile"),
                                      ("field", "field"), ("bundle", "bundle")])
def test_every_kind_is_recognised_and_described(files, key, kind):
    found, path = recognise(files[key])
    assert found == kind and path == files[key]
    lines = describe(files[key])
    assert "valid" in lines[0] and str(files[key]) in lines[0]


def test_builtin_names_and_forced_kinds(files):
    assert recognise("left")[0] == "domain" and recognise("wall_course")[0] == "mission"
    assert recognise("octoroach_slow")[0] == "profile"
    assert recognise(files["domain"], "domain")[0] == "domain"
    with pytest.raises(FileKindError, match="not a mission: mission files are a TOML file with \\[\\[legs\\]\\]"):
        recognise(files["domain"], "mission")
    with pytest.raises(FileKindError, match="'left' is the built-in domain, not an arena"):
        recognise("left", "arena")
    with pytest.raises(FileKindError, match="unknown kind 'map'; valid kinds: domain, arena"):
        recognise(files["domain"], "map")


def test_a_file_of_no_kind_or_two_is_refused_with_what_each_needs(files):
    d = files["dir"]
    (d / "none.toml").write_text('name = "x"\n[goal]\ncenter = [0, 0]\nradius = 5\n')
    with pytest.raises(FileKindError, match="fits no kind.*keys found: goal, name; a domain needs boundary; "
                                            "an arena needs boundary, no \\[goal\\]"):
        recognise(d / "none.toml")
    (d / "two.toml").write_text('name = "x"\n[[legs]]\ndomain = "left"\n[[commands]]\nname = "a"\n')
    with pytest.raises(FileKindError, match="fits mission and profile alike; say which with --kind"):
        recognise(d / "two.toml")
    np.savez(d / "other.npz", x=np.zeros(2))
    with pytest.raises(FileKindError, match="fits no kind.*a field is an .npz field file"):
        recognise(d / "other.npz")
    with pytest.raises(FileKindError, match="nothing.toml: file not found"):
        recognise(d / "nothing.toml")


def test_check_cli(files, capsys):
    assert main(["check", str(files["arena"])]) == 0
    assert "arena 'slalom' is valid" in capsys.readouterr().out
    assert main(["check", str(files["bundle"])]) == 0
    assert "all 9 records verified" in capsys.readouterr().out
    assert main(["check", "left", "--h", "2", "--n-theta", "32"]) == 0
    assert "h = 2 mm, n_theta = 32" in capsys.readouterr().out
    assert main(["check", str(files["mission"]), "--kind", "profile"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a profile" in err[0]


def test_info_describes_bundles(files, capsys):
    assert main(["info", str(files["bundle"])]) == 0
    out = capsys.readouterr().out
    assert "bundle of mission 'wall_course'" in out and "legs             5, on 3 distinct fields" in out
    assert "verified: the manifest and all 9 records" in out and "field 1  domain 'left'" in out
    assert main(["info", str(files["field"])]) == 0
    assert "field of domain 'left'" in capsys.readouterr().out


NUMPY_ONLY = textwrap.dedent("""
    import sys
    class Absent:  # the robot's install: these packages are not there
        def find_spec(self, name, path=None, target=None):
            if name.split('.')[0] in ('scipy', 'pyamg', 'meshio', 'matplotlib', 'shapely', 'yaml', 'PIL'):
                raise ModuleNotFoundError(f"No module named {name!r}", name=name)
    sys.meta_path.insert(0, Absent())
    from srhc_pde.cli import main
    sys.exit(main(sys.argv[1:]))
""")


def numpy_only(*args):
    return subprocess.run([sys.executable, "-c", NUMPY_ONLY, *map(str, args)], capture_output=True, text=True,
                          cwd=ROOT, timeout=120)


def test_the_numpy_only_cli(files):
    out = numpy_only("--help")
    assert out.returncode == 0 and "Traceback" not in out.stderr, out.stderr
    text = " ".join(out.stdout.split())  # argparse wraps lines
    assert "numpy-only install" in text and "check and info work here" in text
    assert "solve a domain's field g and the feedback omega* [needs the full install]" in text
    for args in (["solve", "left", "-o", "x.npz"], ["plan", "--help"]):
        r = numpy_only(*args)
        assert r.returncode == 2 and r.stderr.count("\n") == 1 and "needs the full install" in r.stderr, r.stderr
    for args, needle in ((["info", files["bundle"]], "verified"), (["check", files["bundle"]], "verified"),
                         (["check", "octoroach"], "robot profile 'octoroach' is valid"),
                         (["info", files["field"]], "field of domain 'left'")):
        r = numpy_only(*args)
        assert r.returncode == 0 and needle in r.stdout, r.stderr
    r = numpy_only("check", "left")
    assert r.returncode == 2 and "checking a domain needs the full install (scipy is missing)" in r.stderr


def test_the_full_parser_has_every_command():
    text = build_parser(missing=[]).format_help()
    assert "numpy-only" not in text and "[needs the full install]" not in text
