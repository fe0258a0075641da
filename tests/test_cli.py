"""The CLI through main([...]): outputs, and one clear line plus exit 2 for every bad input."""

import pytest
from conftest import MESHES

from srhc_pde import Field
from srhc_pde.cli import main


def test_solve_info_export_plot(tmp_path, capsys):
    out = tmp_path / "s.npz"
    assert main(["solve", str(MESHES / "straight.toml"), "--h", "4", "--n-theta", "16", "-o", str(out)]) == 0
    cap = capsys.readouterr()
    assert "assembled" in cap.err and "true residual" in cap.out and "iterations" in cap.out
    f = Field.load(out)
    assert f.grid.h == 4.0 and f.grid.n_theta == 16 and f.meta["scheme"] == "aligned"
    assert main(["info", str(out)]) == 0
    assert "straight" in capsys.readouterr().out
    assert main(["export-vtk", str(out), "-o", str(tmp_path / "s.vtu")]) == 0
    assert (tmp_path / "s.vtu").stat().st_size > 0
    assert main(["plot", str(out), "-o", str(tmp_path / "s.png")]) == 0
    assert (tmp_path / "s.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_check(capsys):
    assert main(["check", str(MESHES / "left.toml"), "--h", "2"]) == 0
    out = capsys.readouterr().out
    assert "is valid" in out and "6 vertices" in out


def test_builtin_names(tmp_path, capsys, monkeypatch):
    """Built-in domains and profiles by name, from any directory."""
    monkeypatch.chdir(tmp_path)
    assert main(["check", "straight", "--h", "2"]) == 0
    assert "domain 'straight' is valid" in capsys.readouterr().out
    assert main(["solve", "left", "--h", "5", "--n-theta", "8", "--profile", "octoroach", "-o", "l.npz"]) == 2
    assert "has no [model]" in capsys.readouterr().err  # found by name; it just has no identified model
    _bad(tmp_path, capsys, ["check", "strait"], "built-in domains: straight, left, right")


def test_internal_error_is_not_an_input_error(tmp_path, capsys, monkeypatch):
    """A bug (an exception that is no SrhcError) exits 1 with a short message; --debug shows the traceback."""
    import srhc_pde.numerics.fieldsolve as pipeline

    def broken(*a, **k):
        raise ValueError("a bug")

    monkeypatch.setattr(pipeline, "make_grid", broken)
    assert main(["check", "straight"]) == 1
    err = capsys.readouterr().err
    assert "internal error: ValueError: a bug" in err and "--debug" in err and "Traceback" not in err
    assert main(["--debug", "check", "straight"]) == 1
    assert "Traceback" in capsys.readouterr().err


def test_closed_pipe_exits_quietly():
    """The reader is gone before the command prints (``| true``): exit 0, nothing on stderr."""
    import subprocess
    import sys

    cmd = f"{sys.executable} -m srhc_pde.cli check straight | true"
    out = subprocess.run(["bash", "-o", "pipefail", "-c", cmd], capture_output=True, text=True)
    assert out.returncode == 0 and out.stderr == "", out.stderr


def _bad(tmp_path, capsys, argv, needle):
    before = set(tmp_path.iterdir())
    code = main(argv)
    err = capsys.readouterr().err
    assert code == 2
    assert needle in err, err
    assert "Traceback" not in err
    errors = [line for line in err.splitlines() if "error:" in line]
    assert len(errors) == 1 and needle in errors[0], err
    assert set(tmp_path.iterdir()) == before, "no output file may be left behind"


@pytest.mark.parametrize(
    "args,needle",
    [
        (["solve", "missing.toml"], "domain file not found"),
        (["solve", str(MESHES / "straight.toml"), "--h", "15"], "under two grid cells"),
        (["solve", str(MESHES / "straight.toml"), "--h", "-2"], "h must be"),
        (["solve", str(MESHES / "straight.toml"), "--scheme", "magic"], "invalid choice: 'magic'"),
        (["solve", str(MESHES / "straight.toml"), "--solver", "magic"], "invalid choice: 'magic'"),
        (["solve", str(MESHES / "straight.toml"), "--sigma", "0"], "sigma"),
        (["solve", str(MESHES / "straight.toml"), "--n-theta", "3"], "n_theta"),
    ],
)
def test_bad_solve_inputs(tmp_path, capsys, args, needle):
    _bad(tmp_path, capsys, args + ["-o", str(tmp_path / "out.npz")], needle)


def test_bad_domain_file(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[boundary]\npolygon = [[0, 0], [10, 10], [10, 0], [0, 10]]\n[goal]\ncenter = [5, 5]\nradius = 1\n")
    _bad(tmp_path, capsys, ["solve", str(bad), "-o", str(tmp_path / "o.npz")], "intersects itself")
    _bad(tmp_path, capsys, ["check", str(bad)], "bad.toml")


def test_bad_field_files(tmp_path, capsys):
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip")
    _bad(tmp_path, capsys, ["info", str(junk)], "junk.npz")
    _bad(tmp_path, capsys, ["export-vtk", str(junk), "-o", str(tmp_path / "o.vtu")], "junk.npz")
    _bad(tmp_path, capsys, ["plot", str(junk), "-o", str(tmp_path / "o.png")], "junk.npz")
    _bad(tmp_path, capsys, ["info", str(tmp_path / "nothing.npz")], "not found")


def test_bad_output_paths(tmp_path, capsys, coarse_fields):
    f = coarse_fields["straight"].save(tmp_path / "f.npz")
    _bad(tmp_path, capsys, ["export-vtk", str(f), "-o", str(tmp_path / "o.txt")], ".vtu or .vtk")
    _bad(tmp_path, capsys, ["solve", str(MESHES / "straight.toml"), "-o", str(tmp_path / "no" / "o.npz")],
         "does not exist")


def test_usage_error_exit_code(capsys):
    assert main(["solve"]) == 2
    assert main([]) == 2


def test_failed_solve_leaves_no_file(tmp_path, capsys, monkeypatch):
    """A solve that fails after starting must not leave a field file."""
    import srhc_pde.core.field as field_mod

    def boom(*a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(field_mod, "write_npz", boom)  # the write itself fails
    _bad(tmp_path, capsys, ["solve", str(MESHES / "straight.toml"), "--h", "5", "--n-theta", "16",
                            "-o", str(tmp_path / "o.npz")], "No space left")
    assert not any(p.name.startswith(".o.npz") for p in tmp_path.iterdir())


def _one_leg_mission(tmp_path):
    path = tmp_path / "one.toml"
    path.write_text(f'''name = "one"
profile = "{MESHES}/profiles/octoroach_slow.toml"
[start]
x = 0.0
y = 0.0
theta_deg = 0.0
[resolution]
h = 4.0
n_theta = 16
[[legs]]
domain = "{MESHES}/straight.toml"
heading_deg = 0.0
''')
    return path


def test_mission_with_controller_comparison(tmp_path, capsys):
    import json

    out = tmp_path / "m"
    argv = ["mission", str(_one_leg_mission(tmp_path)), "-o", str(out), "--runs", "100", "--workers", "1",
            "--cache", str(tmp_path / "cache"), "--compare", str(MESHES / "profiles" / "octoroach.toml"), "--mcap"]
    assert main(argv) == 0
    assert (out / "mission.mcap").read_bytes()[:8] == b"\x89MCAP0\r\n"  # content: tests/test_viz.py
    assert json.loads((out / "summary.json").read_text())["mcap_s"] > 0
    doc = json.loads((out / "comparison.json").read_text())
    assert [p["profile"] for p in doc["profiles"]] == ["octoroach-slow", "octoroach"]
    for p in doc["profiles"]:
        (leg,) = p["legs"]
        assert leg["p_star"] >= leg["omega_pde"] - 1e-7
        assert p["mission"]["p_star"] == leg["p_star"]  # one leg: the mission is that leg
    assert "| **mission** |" in (out / "comparison.md").read_text()
    assert "p* (optimal, PDE)" in capsys.readouterr().out


def test_mission_compare_bad_profile(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("name = 'x'\n[[commands]]\nname = 'Go'\n")
    argv = ["mission", str(_one_leg_mission(tmp_path)), "-o", str(tmp_path / "m"), "--runs", "10", "--workers", "1",
            "--cache", str(tmp_path / "cache"), "--compare", str(bad)]
    _bad(tmp_path, capsys, argv, "bad.toml")


def test_mission_closed_loop_on_a_finer_grid(tmp_path, capsys):
    """--closed-loop-h solves the PDE predictions on that grid (recorded, and named in the summary);
    the chained prediction then equals the closed loop solved directly at that spacing."""
    import json

    import srhc_pde
    from srhc_pde.numerics.closedloop import closed_loop_field
    from srhc_pde.missions.mission import load_mission

    out = tmp_path / "m"
    path = _one_leg_mission(tmp_path)
    argv = ["mission", str(path), "-o", str(out), "--runs", "50", "--workers", "1", "--cache", str(tmp_path / "c"),
            "--closed-loop-h", "2"]
    assert main(argv) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["pde_closed_loop_h"] == 2.0 and "chained, h = 2 mm" in (out / "summary.md").read_text()
    m = load_mission(path)
    f = srhc_pde.solve_field(srhc_pde.load_domain(MESHES / "straight.toml"), m.model, h=4.0, n_theta=16)
    direct = closed_loop_field(f, m.profile, m.model, h=2.0).probability([[0.0, 0.0, 0.0]])[0]
    assert abs(s["pde_mission_success"] - direct) < 1e-6
    assert abs(s["legs"][0]["pde_success"] - direct) < 1e-6
    # and extrapolated to h -> 0 with the fields' own grid (h = 4 mm): p_2 + (p_2 - p_4) / (2 - 1)
    ex = s["pde_extrapolated"]
    own = closed_loop_field(f, m.profile, m.model).probability([[0.0, 0.0, 0.0]])[0]
    assert ex["from_h"] == [4.0, 2.0] and abs(ex["fields_grid_mission_success"] - own) < 1e-6 and abs(direct - own) > 1e-3
    assert abs(ex["mission_success"] - min(1.0, max(0.0, 2 * direct - own))) < 1e-6
    assert abs(ex["legs"][0] - ex["mission_success"]) < 1e-9 and "extrapolated to h -> 0 from h = 4 and 2 mm" in \
        (out / "summary.md").read_text()
    _bad(tmp_path, capsys, argv[:-1] + ["0"], "--closed-loop-h")
