"""Mission files and their checks (the wall course, bad legs, workspaces, bad files)."""

import re

import numpy as np
import pytest
from conftest import MESHES

from srhc_pde.core.errors import SrhcError
from srhc_pde.missions.mission import MissionError, load_mission, relocated_mission_text

PROFILE = MESHES / "profiles" / "octoroach.toml"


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


def test_unknown_keys_in_missions_and_profiles(tmp_path):
    from srhc_pde.core.commands import ProfileError, load_profile

    text = (MESHES / "profiles" / "octoroach.toml").read_text()
    (tmp_path / "p.toml").write_text(text.replace("rate = -0.6", "rte = -0.6"))
    with pytest.raises(ProfileError, match=r"\[\[commands\]\] 0: unknown key 'rte'; valid keys: rate"):
        load_profile(tmp_path / "p.toml")
    m = relocated_mission_text("wall_course")
    (tmp_path / "m.toml").write_text(m.replace("heading_deg = 90.0", "heading = 90.0"))
    with pytest.raises(MissionError, match="leg 3: unknown key 'heading'; valid keys: heading_deg"):
        load_mission(tmp_path / "m.toml")
    (tmp_path / "m.toml").write_text(m.replace("feedback_hz", "feedback_rate"))
    with pytest.raises(MissionError, match="unknown key 'feedback_rate'; valid keys: feedback_hz"):
        load_mission(tmp_path / "m.toml")


def test_relocated_mission_text_makes_its_paths_absolute(tmp_path):
    text = relocated_mission_text("wall_course", resolution=(2.0, 32))
    assert f'profile = "{MESHES / "profiles" / "octoroach.toml"}"' in text
    assert f'domain = "{MESHES / "left.toml"}"' in text and text.endswith("[resolution]\nh = 2.0\nn_theta = 32\n")
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "wc.toml").write_text(text)
    copy, original = load_mission(tmp_path / "sub" / "wc.toml"), load_mission("wall_course")
    assert copy.resolution == (2.0, 32)
    assert [leg.domain.digest() for leg in copy.legs] == [leg.domain.digest() for leg in original.legs]
    (tmp_path / "sub" / "wc.toml").write_text(text.replace('profile = "/', 'profile = "/nonexistent/'))
    with pytest.raises(SrhcError, match="nonexistent"):  # the copy's paths are its own: no silent fallback
        load_mission(tmp_path / "sub" / "wc.toml")
    with pytest.raises(MissionError, match="has a \\[resolution\\] table already"):
        relocated_mission_text(tmp_path / "sub" / "wc.toml", resolution=(1.0, 64))

