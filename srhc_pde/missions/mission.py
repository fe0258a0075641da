"""Missions: a start state, a model, a robot profile and a sequence of placed legs.

A mission file is TOML (paths relative to it; headings in degrees)::

    name = "wall_course"
    profile = "profiles/octoroach.toml"
    feedback_hz = 3.0
    mode = "omega"                 # the quantized ω* controller
    workspace = "workspace.msh"    # optional: every placed domain must lie inside it
    [start]
    x = 0.0                        # mm
    y = 0.0
    theta_deg = 0.0
    [model]                        # optional: default the profile's [model], else 20 mm/s, 0.25
    v = 20.0                       # mm/s
    sigma = 0.25                   # rad/√s
    [resolution]                   # optional; default: the domain's default resolution
    h = 2.0
    n_theta = 32
    [[legs]]
    domain = "straight.toml"
    heading_deg = 0.0              # chained: origin at the previous goal centre (the start for leg 0)
    [[legs]]
    domain = "left.toml"
    pose = [400.0, 0.0, 0.0]       # or explicit: origin x, y (mm) and heading (deg)

Checks (errors name the leg): successive waypoints (start, then each goal centre) more than
2ε apart; each leg's domain contains the goal disc it starts from (the previous leg's, or the
start point for leg 0) and its own goal disc; each domain inside the workspace when given.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.commands import RobotProfile, load_profile
from ..core.domain import Domain
from ..formats.domainfile import load_domain, read_boundary_mesh
from ..core.errors import check_keys, read_number, read_toml
from ..core.geometry import Pose, Region
from ..core.model import DubinsModel
from ..core.resources import hint, locate
from ..core.controller import MODES
from ..core.errors import MissionError
from .fields import mission_legs

__all__ = ["MissionError", "MissionLeg", "Mission", "load_mission", "write_mission", "check_mission", "MODES", "relocated_mission_text",
           "leg_starts"]



@dataclass(frozen=True)
class MissionLeg:
    """One leg: a domain and its placement in the world."""

    domain: Domain
    pose: Pose
    source: str = ""

    def goal_world(self) -> np.ndarray:
        """Goal centre in world coordinates (mm)."""
        return self.pose.points_to_world(np.array([self.domain.goal.center]))[0]


@dataclass(frozen=True)
class Mission:
    """A validated mission (see the module docstring)."""

    name: str
    start: tuple
    model: DubinsModel
    profile: RobotProfile
    legs: tuple
    feedback_hz: float = 3.0
    resolution: tuple = (None, None)
    workspace: Region | None = None
    mode: str = "omega"
    source: str = ""

    def controller_legs(self, cache_dir=None, progress=None, mode: str | None = None) -> list:
        """The legs of this mission's controller: fields solved or loaded from the cache
        (:func:`~srhc_pde.missions.fields.mission_legs`; what
        :meth:`SwitchingController.from_mission <srhc_pde.core.controller.SwitchingController.from_mission>` flies)."""
        return mission_legs(self, cache_dir=cache_dir, progress=progress, mode=mode)

    @property
    def waypoints(self) -> np.ndarray:
        """Start position and every goal centre, world frame, ``(n_legs + 1, 2)``."""
        return np.vstack([np.array(self.start[:2])] + [leg.goal_world() for leg in self.legs])


def leg_starts(mission: Mission, legs) -> list[np.ndarray]:
    """Local start state of each leg: the previous waypoint, heading along the leg's frame (the
    mission's start heading for leg 0)."""
    wps = mission.waypoints
    out = []
    for i, leg in enumerate(legs):
        theta = mission.start[2] if i == 0 else leg.pose.phi
        out.append(leg.pose.to_local(np.array([[wps[i][0], wps[i][1], theta]]))[0])
    return out


def _disc_inside(domain: Domain, center_local, radius: float) -> tuple[bool, float]:
    c = np.asarray(center_local, float).reshape(1, 2)
    if not domain.contains(c)[0]:
        return False, -math.inf
    clearance = float(domain.region.distance_to_boundary(c)[0])
    return clearance > radius, clearance


def check_mission(mission: Mission) -> None:
    """Raise :class:`MissionError` (naming the leg) if the mission breaks a waypoint condition."""
    where = f"mission {mission.name!r}" + (f" ({mission.source})" if mission.source else "")
    wps = mission.waypoints
    for i, leg in enumerate(mission.legs):
        eps = leg.domain.goal.radius
        prev_eps = mission.legs[i - 1].domain.goal.radius if i else 0.0
        gap = float(np.hypot(*(wps[i + 1] - wps[i])))
        need = 2 * max(eps, prev_eps)
        if gap <= need:
            raise MissionError(f"{where}: leg {i} ({leg.domain.name}): its goal is {gap:g} mm from the previous "
                               f"waypoint; successive waypoints must be more than 2*epsilon = {need:g} mm apart")
        start_local = leg.pose.to_local(np.array([[wps[i][0], wps[i][1], 0.0]]))[0, :2]
        if i == 0:
            if not leg.domain.contains(start_local[None])[0]:
                raise MissionError(f"{where}: leg 0 ({leg.domain.name}): the start ({wps[0][0]:g}, {wps[0][1]:g}) "
                                   "mm is not inside its domain")
        else:
            ok, clearance = _disc_inside(leg.domain, start_local, prev_eps)
            if not ok:
                raise MissionError(
                    f"{where}: leg {i} ({leg.domain.name}): its domain does not contain the goal disc it starts "
                    f"from (leg {i - 1}'s, centre ({wps[i][0]:g}, {wps[i][1]:g}) mm, radius {prev_eps:g} mm; "
                    f"clearance {clearance:g} mm); move the placement or enlarge the domain")
        if mission.workspace is not None:
            outer = leg.pose.points_to_world(leg.domain.region.outer)
            closed = np.vstack([outer, outer[:1]])
            samples = np.vstack([np.linspace(a, b, max(2, int(np.hypot(*(b - a))) + 1))
                                 for a, b in zip(closed[:-1], closed[1:])])
            inside = mission.workspace.contains(samples) | (mission.workspace.distance_to_boundary(samples) < 1e-6)
            if not inside.all():
                bad = samples[~inside][0]
                raise MissionError(f"{where}: leg {i} ({leg.domain.name}): its domain leaves the workspace at "
                                   f"({bad[0]:.1f}, {bad[1]:.1f}) mm")


def _number(table: dict, key: str, where: str, default=None) -> float:
    return read_number(table, key, where, MissionError, default)


def _relative(base: Path, value, kind: str) -> Path:
    """A file named in a mission: relative to the mission file, else a built-in ``kind`` by name."""
    p = base / str(value)
    return p if p.exists() else locate(str(value), kind)


def load_mission(path) -> Mission:
    """Read and check a mission file (or the built-in ``"wall_course"``). Files it names are
    relative to it; a name that is no such file may be a built-in (``profile = "octoroach"``,
    ``domain = "straight"``).

    Raises
    ------
    MissionError, DomainError, ProfileError
        With the file (and leg) named.
    """
    path = locate(path, "mission")
    data = read_toml(path, "mission file", MissionError, hint("mission"))
    base = path.parent
    check_keys(data, ("name", "profile", "feedback_hz", "mode", "workspace", "start", "model", "resolution", "legs"),
               str(path), MissionError)
    for table, keys in (("start", ("x", "y", "theta_deg")), ("model", ("v", "sigma")),
                        ("resolution", ("h", "n_theta"))):
        check_keys(data.get(table), keys, f"{path} [{table}]", MissionError)
    start_t = data.get("start", {})
    if not isinstance(start_t, dict):
        raise MissionError(f"{path}: [start] must be a table with x, y (mm) and theta_deg")
    start = (_number(start_t, "x", f"{path} [start]", 0.0), _number(start_t, "y", f"{path} [start]", 0.0),
             math.radians(_number(start_t, "theta_deg", f"{path} [start]", 0.0)))
    if "profile" not in data:
        raise MissionError(f"{path}: missing 'profile = FILE' (a robot profile TOML)")
    profile = load_profile(_relative(base, data["profile"], "profile"))
    # the model: the mission's [model], else the profile's (from `srhc-pde identify`), else the paper's
    identified = profile.model or (20.0, 0.25)
    m = data.get("model", {})
    model = DubinsModel(_number(m, "v", f"{path} [model]", identified[0]),
                        _number(m, "sigma", f"{path} [model]", identified[1]))
    feedback_hz = _number(data, "feedback_hz", str(path), 3.0)
    if feedback_hz <= 0:
        raise MissionError(f"{path}: feedback_hz must be > 0, got {feedback_hz:g}")
    mode = str(data.get("mode", "omega"))
    if mode not in MODES:
        raise MissionError(f"{path}: unknown mode {mode!r}; valid modes: {', '.join(MODES)}")
    res = data.get("resolution", {})
    resolution = (res.get("h"), res.get("n_theta"))
    workspace = read_boundary_mesh(base / str(data["workspace"])) if "workspace" in data else None
    legs_t = data.get("legs")
    if not isinstance(legs_t, list) or not legs_t:
        raise MissionError(f"{path}: no [[legs]]")
    legs = []
    origin = np.array(start[:2])
    for i, lt in enumerate(legs_t):
        where = f"{path}: leg {i}"
        check_keys(lt, ("domain", "pose", "heading_deg"), where, MissionError)
        if "domain" not in lt:
            raise MissionError(f"{where}: missing 'domain = FILE'")
        domain = load_domain(_relative(base, lt["domain"], "domain"))
        if ("pose" in lt) == ("heading_deg" in lt):
            raise MissionError(f"{where}: give exactly one of 'pose = [x, y, phi_deg]' or 'heading_deg' (chained)")
        if "pose" in lt:
            pose_v = lt["pose"]
            if not isinstance(pose_v, list) or len(pose_v) != 3:
                raise MissionError(f"{where}: 'pose' must be [x mm, y mm, phi_deg]")
            pose = Pose(float(pose_v[0]), float(pose_v[1]), math.radians(float(pose_v[2])))
        else:
            pose = Pose(float(origin[0]), float(origin[1]), math.radians(_number(lt, "heading_deg", where)))
        leg = MissionLeg(domain, pose, domain.source)
        legs.append(leg)
        origin = leg.goal_world()
    mission = Mission(str(data.get("name", path.stem)), start, model, profile, tuple(legs), feedback_hz,
                      resolution, workspace, mode, str(path))
    check_mission(mission)
    return mission


def relocated_mission_text(path, resolution: tuple[float, int] | None = None) -> str:
    """The text of the mission file ``path`` (or a built-in mission's name) with its relative
    ``profile`` and ``domain`` paths made absolute, so an edited copy can be written anywhere;
    with ``resolution`` ``(h mm, n_theta)`` a ``[resolution]`` table is appended.

    Raises
    ------
    MissionError
        ``resolution`` given for a file that has a ``[resolution]`` table already.
    """
    import json
    import re

    path = locate(path, "mission")
    text = path.read_text()

    def absolute(m):
        target = path.parent / m.group(2)
        return f"{m.group(1)}{json.dumps(str(target))}" if not Path(m.group(2)).is_absolute() and target.exists() else m.group(0)

    text = re.sub(r'(?m)^(\s*(?:profile|domain)\s*=\s*)"([^"]+)"', absolute, text)
    if resolution is not None:
        if re.search(r"(?m)^\s*\[resolution\]", text):
            raise MissionError(f"{path}: has a [resolution] table already")
        h, n_theta = resolution
        text = text.rstrip("\n") + f"\n\n[resolution]\nh = {float(h)!r}\nn_theta = {int(n_theta)}\n"
    return text


def write_mission(mission: Mission, out_dir) -> Path:
    """Write ``mission`` as files :func:`load_mission` reads back: ``out_dir/mission.toml``, its
    profile (``profile.toml``) and every leg's domain (``legs/leg_XX.toml``; legs sharing a domain
    share the file), each atomically. Returns the mission file's path."""
    import json

    from ..core.files import atomic_write

    if not mission.model.sigma_is_constant:
        raise MissionError(f"mission {mission.name!r}: a state-dependent sigma cannot be written to a mission file")
    out = Path(out_dir)
    (out / "legs").mkdir(parents=True, exist_ok=True)

    def write(path: Path, text: str):
        atomic_write(path, lambda tmp: tmp.write_text(text))

    write(out / "profile.toml", mission.profile.to_toml())
    files: dict[str, str] = {}
    legs = []
    for i, leg in enumerate(mission.legs):
        key = leg.domain.digest()
        if key not in files:
            files[key] = f"legs/leg_{len(files):02d}.toml"
            write(out / files[key], leg.domain.to_toml(f"mission {mission.name}, leg {i}"))
        p = leg.pose
        legs += ["", "[[legs]]", f"domain = {json.dumps(files[key])}",
                 f"pose = [{p.x!r}, {p.y!r}, {math.degrees(p.phi)!r}]"]
    x, y, theta = mission.start
    lines = [f"name = {json.dumps(mission.name)}", 'profile = "profile.toml"', f"feedback_hz = {mission.feedback_hz!r}",
             f"mode = {json.dumps(mission.mode)}", "", "[start]", f"x = {float(x)!r}", f"y = {float(y)!r}",
             f"theta_deg = {math.degrees(theta)!r}", "", "[model]", f"v = {mission.model.v!r}",
             f"sigma = {mission.model.sigma!r}"]
    h, n_theta = mission.resolution
    if h is not None or n_theta is not None:
        lines += ["", "[resolution]"] + ([f"h = {float(h)!r}"] if h is not None else []) + (
            [f"n_theta = {int(n_theta)}"] if n_theta is not None else [])
    write(out / "mission.toml", "\n".join(lines + legs) + "\n")
    return out / "mission.toml"
