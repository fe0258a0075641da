"""Profiles, quantization, the switching controller, missions and their checks."""

import math
import re
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from conftest import MESHES, ROOT

from srhc_pde.core.commands import ProfileError, load_profile
from srhc_pde.core.controller import SwitchingController
from srhc_pde.core.geometry import Pose
from srhc_pde.core.legs import Leg
from srhc_pde.missions.mission import MissionError, load_mission

PROFILE = MESHES / "profiles" / "octoroach.toml"


@pytest.fixture(scope="module")
def profile():
    return load_profile(PROFILE)


@pytest.mark.parametrize(
    "omega,name",
    [(-1.0, "Sharp clockwise"), (-0.125 - 1e-12, "Sharp clockwise"), (-0.125, "Clockwise"),
     (-0.0625 - 1e-12, "Clockwise"), (-0.0625, "Straight"), (0.0, "Straight"), (0.0625, "Straight"),
     (0.0625 + 1e-12, "Counter-clockwise"), (0.125, "Counter-clockwise"), (0.125 + 1e-12, "Sharp counter-clockwise"),
     (5.0, "Sharp counter-clockwise"), (-math.inf, "Sharp clockwise"), (math.inf, "Sharp counter-clockwise")],
)
def test_table1_quantization_at_every_boundary(profile, omega, name):
    assert profile.names[profile.quantize_one(omega)] == name
    assert profile.names[int(profile.quantize(np.array([omega]))[0])] == name


def test_table1_gains_and_typo_fix(profile):
    gains = {c.name: c.gains for c in profile.commands}
    assert gains == {"Sharp clockwise": (90, 0), "Clockwise": (80, 40), "Straight": (80, 80),
                     "Counter-clockwise": (40, 80), "Sharp counter-clockwise": (0, 90)}
    assert profile.stop_gains == (0, 0)
    assert profile.quantize_one(float("nan")) == -1


def _profile_text(ranges):
    out = ['name = "t"']
    for name, lo, hi, li, hi_inc in ranges:
        out.append(textwrap.dedent(f"""
        [[commands]]
        name = "{name}"
        omega_min = {lo}
        omega_max = {hi}
        min_inclusive = {str(li).lower()}
        max_inclusive = {str(hi_inc).lower()}
        gains = [1, 1]
        rate = 0.0
        speed = 10.0"""))
    return "\n".join(out)


@pytest.mark.parametrize(
    "ranges,needle",
    [
        ([("a", "-inf", 0.0, False, True), ("b", 0.1, "inf", False, False)], "gap in ω between commands 'a'"),
        ([("a", "-inf", 0.2, False, True), ("b", 0.1, "inf", False, False)], "overlap"),
        ([("a", "-inf", 0.0, False, True), ("b", 0.0, "inf", True, False)], "belongs to both"),
        ([("a", "-inf", 0.0, False, False), ("b", 0.0, "inf", False, False)], "belongs to neither"),
        ([("a", -1.0, "inf", True, False)], "not covered"),
        ([("a", "-inf", 1.0, False, True)], "not covered"),
    ],
)
def test_bad_profiles_name_the_command(tmp_path, ranges, needle):
    p = tmp_path / "p.toml"
    p.write_text(_profile_text(ranges))
    with pytest.raises(ProfileError, match=needle):
        load_profile(p)


@pytest.fixture(scope="module")
def controller(coarse_fields, profile):
    """Straight then Left, chained, on the coarse fields."""
    legs = [Leg(coarse_fields["straight"], Pose(0.0, 0.0, 0.0)), Leg(coarse_fields["left"], Pose(200.0, 0.0, 0.0))]
    return SwitchingController(legs, profile)


def test_step_maps_world_to_leg_frame(coarse_fields, profile):
    f = coarse_fields["left"]
    pose = Pose(300.0, -40.0, 0.7)
    c = SwitchingController([Leg(f, pose)], profile)
    q_local = np.array([[20.0, 10.0, 0.3]])
    w = pose.to_world(q_local)[0]
    cmd = c.step(w[0], w[1], w[2], 0.0)
    expect = f.omega(q_local)[0]
    assert cmd.omega == pytest.approx(expect, rel=1e-6, abs=1e-9)  # the controller keeps ω* in float32
    assert cmd.name == profile.names[profile.quantize_one(expect)]
    assert cmd.rate == profile.commands[cmd.index].rate and cmd.speed == profile.commands[cmd.index].speed


def test_switches_on_goal_boundary_and_stops_after_last(controller):
    c = controller
    c.reset()
    assert c.step(150.0, 0.0, 0.0, 0.0).leg == 0
    # just outside the first goal circle (centre (200, 0), radius 20): still leg 0
    assert c.step(179.9, 0.0, 0.0, 1.0).leg == 0
    # on the circle: switch to leg 1, whose command comes from the left field at once
    cmd = c.step(180.0, 0.0, 0.0, 2.0)
    assert cmd.leg == 1 and cmd.name != "Stop"
    # the final goal (left goal at local (100, 130) -> world (300, 130))
    done = c.step(300.0, 130.0, 1.5, 3.0)
    assert done.done and done.name == "Stop" and done.gains == (0, 0)
    assert c.step(0.0, 0.0, 0.0, 4.0).done  # stays stopped


@pytest.mark.parametrize(
    "pose,reason",
    [((float("nan"), 0.0, 0.0, 1.0), "not finite"), ((0.0, 0.0, float("inf"), 1.0), "not finite"),
     ((-100.0, 0.0, 0.0, 1.0), "outside the domain"), (("x", 0.0, 0.0, 1.0), "not numeric"),
     ((0.0, 0.0, 0.0, -5.0), "time went backwards")],
)
def test_faults_give_stop_with_reason_and_then_resume(controller, pose, reason):
    c = controller
    c.reset()
    c.step(0.0, 0.0, 0.0, 0.0)
    cmd = c.step(*pose)
    assert cmd.name == "Stop" and cmd.gains == (0, 0) and reason in cmd.reason and not cmd.done
    assert c.step(10.0, 0.0, 0.0, 2.0).name != "Stop"


def test_controller_imports_without_heavy_packages():
    code = textwrap.dedent("""
        import sys
        class Block:
            def find_spec(self, name, path=None, target=None):
                if name.split('.')[0] in ('scipy', 'pyamg', 'meshio', 'matplotlib'):
                    raise ImportError('blocked: ' + name)
        sys.meta_path.insert(0, Block())
        import numpy as np
        from srhc_pde.core.controller import SwitchingController
        from srhc_pde.core.legs import Leg
        from srhc_pde.core.commands import load_profile
        from srhc_pde.core.field import Field
        from srhc_pde.core.purepursuit import PurePursuitController
        print('ok')
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr


def test_step_gives_the_vectorized_commands(controller):
    """The scalar control-loop path and the vectorized one (Monte Carlo) give the same commands."""
    c = controller
    rng = np.random.default_rng(3)
    q = np.column_stack([rng.uniform(-20, 170, 200), rng.uniform(-40, 40, 200), rng.uniform(-3, 3, 200)])
    idx = c.command_indices(0, q)
    for qi, ii in zip(q, idx):
        c.reset()
        assert c.step(*qi, 0.0).index == ii


def test_wall_course_mission():
    m = load_mission(MESHES / "wall_course.toml")
    assert [leg.domain.name for leg in m.legs] == ["straight", "straight", "left", "right", "straight"]
    assert np.allclose(m.waypoints[-1], [830.0, 230.0])
    assert np.allclose(m.waypoints, [[0, 0], [200, 0], [400, 0], [500, 130], [630, 230], [830, 230]])
    assert m.start == (0.0, 0.0, 0.0) and m.model.v == 20.0 and m.feedback_hz == 3.0


def _mission(tmp_path, legs_toml, extra=""):
    p = tmp_path / "m.toml"
    p.write_text(f'name = "m"\nprofile = "{PROFILE}"\n{extra}\n[start]\nx = 0.0\ny = 0.0\ntheta_deg = 0.0\n'
                 + legs_toml)
    return p


def _leg(domain, **kw):
    body = "\n".join(f"{k} = {v}" for k, v in kw.items())
    return f'[[legs]]\ndomain = "{MESHES / domain}"\n{body}\n'


@pytest.mark.parametrize(
    "legs,needle",
    [
        (_leg("straight.toml", heading_deg=0) + _leg("straight.toml", pose="[20.0, 0.0, 0.0]"),
         "leg 1 (straight): its goal is 20 mm from the previous waypoint; successive waypoints must be more than 2*epsilon"),
        (_leg("straight.toml", heading_deg=0) + _leg("left.toml", pose="[260.0, 0.0, 0.0]"),
         "leg 1 (left): its domain does not contain the goal disc it starts from"),
        (_leg("straight.toml", pose="[100.0, 300.0, 0.0]"), "leg 0 (straight): the start (0, 0) mm is not inside"),
        (_leg("straight.toml", heading_deg=0, pose="[0.0, 0.0, 0.0]"), "exactly one of"),
        (_leg("straight.toml"), "exactly one of"),
        ("", "no [[legs]]"),
        (_leg("nothere.toml", heading_deg=0), "domain file not found"),
    ],
)
def test_mission_checks_name_the_leg(tmp_path, legs, needle):
    with pytest.raises((MissionError, ValueError), match=re.escape(needle)):
        load_mission(_mission(tmp_path, legs))


def test_mission_workspace_check(tmp_path):
    import meshio

    pts = np.array([[-40, -60, 0], [250, -60, 0], [250, 60, 0], [-40, 60, 0]], float)
    meshio.write(tmp_path / "ws.vtu", meshio.Mesh(pts, [("line", np.array([[0, 1], [1, 2], [2, 3], [3, 0]]))]))
    ok = _mission(tmp_path, _leg("straight.toml", heading_deg=0), extra=f'workspace = "{tmp_path / "ws.vtu"}"')
    assert load_mission(ok).workspace is not None
    bad = _mission(tmp_path, _leg("straight.toml", heading_deg=0) + _leg("straight.toml", heading_deg=0),
                   extra=f'workspace = "{tmp_path / "ws.vtu"}"')
    with pytest.raises(MissionError, match=r"leg 1 \(straight\): its domain leaves the workspace"):
        load_mission(bad)


def test_mission_bad_files(tmp_path):
    with pytest.raises(MissionError, match="mission file not found"):
        load_mission(tmp_path / "none.toml")
    p = tmp_path / "m.toml"
    p.write_text('name = "m"\n' + _leg("straight.toml", heading_deg=0))
    with pytest.raises(MissionError, match="missing 'profile"):
        load_mission(p)
    p.write_text(f'name = "m"\nprofile = "{PROFILE}"\nmode = "magic"\n' + _leg("straight.toml", heading_deg=0))
    with pytest.raises(MissionError, match="valid modes"):
        load_mission(p)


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

    from srhc_pde.missions.cache import cached_field, field_cache_path
    from srhc_pde.core.field import Field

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
