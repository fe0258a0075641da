"""The re-planner (issue 27): recovery from the pose, the rest of the route at waypoints, arena
changes, the leg-frame field cache, and its controller's contract (never raises, Stop with a reason)."""

import math
import time

import numpy as np
import pytest
import shapely

from srhc_pde.core.controller import SwitchingController
from srhc_pde.montecarlo.arenarun import fly_in_arena
from srhc_pde.planning.arena import Arena, ArenaError
from srhc_pde.planning.replanner import Replanner

RES = (4.0, 16)  # coarse: every solve a fraction of a second


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("replan-cache")


def room():
    """A 1200 x 600 mm room with a box in the middle of its lower half."""
    return Arena("room", shapely.box(0, 0, 1200, 600).difference(shapely.box(500, 0, 700, 250)))


def replanner(cache, **kw):
    return Replanner(room(), (1100.0, 300.0), profile=kw.pop("profile", "octoroach"),
                     resolution=kw.pop("resolution", RES), cache_dir=cache, **kw)


def in_leg(leg, x, y):
    q = leg.pose.to_local(np.array([[x, y, 0.0]]))
    return bool(leg.field.domain.contains(q[:, :2])[0])


def test_plan_keeps_the_half_width_and_reuses_leg_frame_fields(cache):
    r = replanner(cache)
    ctrl = r.controller((100.0, 300.0, 0.0), blocking=True)
    true, planning = r.free()
    assert r.inflate == 30.0  # the profile's half-width
    for p in ctrl.legs:
        assert true.boundary.distance(p.world) >= 30.0 - 1e-6 or p.world.within(planning.buffer(1e-6))
    # the fields are written to the disk cache in the background; flush waits for them
    r.flush()
    from srhc_pde.missions.cache import field_cache_path
    assert all(field_cache_path(p.leg.field.domain, r.model, *RES, cache).is_file() for p in ctrl.legs)
    # the same route moved rigidly (start and goal 40 mm up): the standard legs cost no solve
    solved = r.counts["solved"]
    moved = Replanner(Arena("room", shapely.box(0, 0, 1200, 600).difference(shapely.box(500, -40, 700, 210))),
                      (1100.0, 300.0), resolution=RES, cache_dir=cache)
    moved.controller((100.0, 300.0, 0.0), blocking=True)
    standard = [p for p in ctrl.legs if p.leg.field.domain.name.startswith("corridor-")]
    assert standard and moved.counts["solved"] <= len(ctrl.legs) - len({p.leg.field.domain.digest() for p in standard})
    assert r.counts["solved"] == solved


def test_leaving_the_leg_replans_from_the_pose_and_leaving_into_the_next_is_a_switch(cache):
    r = replanner(cache)
    ctrl = r.controller((100.0, 300.0, 0.0), blocking=True)
    first = ctrl.legs[0].leg
    # off the first leg's domain, in open floor: Stop-free re-plan from the pose, charged as replan_s
    x, y = 200.0, 300.0 + 70.0 + 15.0
    assert not in_leg(first, x, y) and r.in_free_space(x, y)
    cmd = ctrl.step(x, y, 0.0, 0.0)
    assert cmd.index >= 0 and cmd.replan_s > 0 and ctrl.replans == 1, cmd
    assert in_leg(ctrl.legs[0].leg, x, y)
    assert any("left leg 0" in what for _, what in ctrl.events)
    # the next step on the new leg: no re-plan, nothing charged
    cmd = ctrl.step(x + 1.0, y, 0.0, 0.5)
    assert cmd.replan_s == 0.0 and ctrl.replans == 1
    # from the start again, a pose outside leg 0 but inside leg 1 (not its goal): a switch
    ctrl.reset()
    l0, l1 = ctrl.legs[0].leg, ctrl.legs[1].leg
    pts = [(x, y) for x in np.arange(0, 1200, 5.0) for y in np.arange(0, 600, 5.0)
           if in_leg(l1, x, y) and not in_leg(l0, x, y) and not l0.field.domain.goal.contains(
               l0.pose.to_local(np.array([[x, y, 0.0]]))[:, :2])[0] and r.in_free_space(x, y)
           and not l1.field.domain.goal.contains(l1.pose.to_local(np.array([[x, y, 0.0]]))[:, :2])[0]]
    assert pts
    cmd = ctrl.step(*pts[0], l1.pose.phi, 1.0)
    assert cmd.leg == 1 and cmd.index >= 0 and ctrl.replans == 0


def test_a_pose_near_a_wall_starts_a_recovery_and_a_hopeless_one_ends_the_run(cache):
    r = replanner(cache)
    ctrl = r.controller((100.0, 300.0, 0.0), blocking=True)
    # 12 mm from the top wall (the planning keeps 30 + 25 mm), heading along it: a recovery leg
    cmd = ctrl.step(300.0, 588.0, 0.0, 0.0)
    assert cmd.index >= 0 and ctrl.replans == 1 and not ctrl.ended, cmd
    # 3 mm from the wall heading along it (inside the 5 mm margin of a recovery's room): a smaller
    # margin, so that the recovery leg holds the pose and the robot flies it
    ctrl.reset()
    cmd = ctrl.step(300.0, 597.0, 0.0, 0.0)
    assert cmd.index >= 0 and ctrl.replans == 1 and in_leg(ctrl.legs[0].leg, 300.0, 597.0), cmd
    # 3 mm from the wall heading into it: no command clears it; the run ends with a Stop that says so
    ctrl.reset()
    cmd = ctrl.step(300.0, 597.0, math.radians(80.0), 0.0)
    assert cmd.index < 0 and "no command can clear the walls" in cmd.reason and ctrl.ended
    assert ctrl.step(300.0, 597.0, math.radians(80.0), 0.5).reason == cmd.reason  # stays ended, no loop
    # not even an eighth of a turn is held there; heading along the wall, some command clears
    assert not r.clears((300.0, 597.0, math.radians(80.0)), math.radians(45.0))
    assert r.clears((300.0, 597.0, 0.0))
    # touching a wall: Stop with the reason
    ctrl.reset()
    cmd = ctrl.step(600.0, 100.0, 0.0, 0.0)
    assert cmd.index < 0 and "inside a wall or obstacle" in cmd.reason


def test_a_recovery_far_from_every_old_goal_starts_a_new_route_from_a_pose_at_the_wall(cache):
    # the slow profile's first recovery leg reaches 80 mm; 1.3 mm from the top wall, the nearest
    # point well clear of the walls lies 80.3 mm away, and the last leg's goal far beyond reach
    from shapely.ops import nearest_points

    r = replanner(cache, profile="octoroach_slow")
    legs = r.plan((100.0, 300.0, 0.0))
    pose = (300.0, 598.7, 0.0)
    s = r.settings
    reach = max(s.max_leg_mm - r.turn_diameter_mm(), 1.5 * s.min_spacing_mm)
    clear = r.arena().shrunk(max(s.clearances_mm)).difference(shapely.Point(pose[:2]).buffer(1.1 * s.min_spacing_mm))
    assert nearest_points(shapely.Point(pose[:2]), clear)[1].distance(shapely.Point(pose[:2])) > reach
    out = r.recovery(pose, legs, len(legs) - 1)  # was a PlanError: the start within the half-width
    assert in_leg(out[0].leg, *pose[:2]) and "recovery" in out[0].leg.name
    assert np.allclose(out[-1].leg.goal_world(), r.goal)
    for a, b in zip(out, out[1:]):  # each goal disc lies in the next leg's domain
        assert in_leg(b.leg, *a.leg.goal_world())


def test_arena_changes_replan_later_legs_or_stop_and_replan_now(cache):
    r = replanner(cache)
    ctrl = r.controller((100.0, 300.0, 0.0), blocking=True)
    last = ctrl.legs[-2].world
    # an obstacle across a later leg: the rest is re-planned at the next waypoint, around it
    box = shapely.box(*last.centroid.buffer(25).bounds)
    ids = r.update_arena(add=[box])
    assert ids == ["obstacle-0"]
    cmd = ctrl.step(100.0, 300.0, 0.0, 0.0)
    assert cmd.index >= 0 and ctrl.replans == 0  # the current leg is still valid: flown on
    wp0 = ctrl.legs[0].leg.goal_world()
    cmd = ctrl.step(wp0[0], wp0[1], 0.0, 1.0)  # the first waypoint reached
    assert ctrl.replans == 1 and cmd.replan_s > 0
    grown = box.buffer(30.0)
    assert all(p.world.intersection(grown).area < 1e-6 for p in ctrl.legs)
    # an obstacle over the current leg ahead of the robot: re-planned from the pose at once
    x, y = wp0[0] + 5.0, wp0[1]
    ahead = shapely.box(*shapely.Point(ctrl.legs[0].leg.goal_world()).buffer(15).bounds)
    r.update_arena(add={"box": ahead})
    cmd = ctrl.step(x, y, 0.0, 2.0)
    assert ctrl.replans == 2 and cmd.replan_s > 0
    assert all(p.world.intersection(ahead.buffer(30.0)).area < 1e-6 for p in ctrl.legs)
    # bad changes: clear errors, nothing changed
    version = r.version
    with pytest.raises(ArenaError, match="no added obstacle has the id 'nope'.*obstacle-0, box"):
        r.update_arena(remove=["nope"])
    with pytest.raises(ArenaError, match="already there"):
        r.update_arena(add={"box": [(0, 0), (10, 0), (10, 10)]})
    with pytest.raises(ArenaError, match="not a valid polygon"):
        r.update_arena(add=[[(0, 0), (10, 10), (10, 0), (0, 10)]])
    assert r.version == version


def test_an_obstacle_over_the_robot_and_a_goal_cut_off(cache):
    r = replanner(cache)
    ctrl = r.controller((100.0, 300.0, 0.0), blocking=True)
    r.update_arena(add={"person": shapely.Point(100.0, 300.0).buffer(40.0)})
    cmd = ctrl.step(100.0, 300.0, 0.0, 0.0)
    assert cmd.index < 0 and "obstacle 'person' covers the robot" in cmd.reason
    r.update_arena(remove=["person"])
    cmd = ctrl.step(100.0, 300.0, 0.0, 0.5)
    assert cmd.index >= 0, cmd
    # a wall across the room cuts the goal off: Stop "no route", keep listening, go on when reopened
    r.update_arena(add={"wall": shapely.box(850, 0, 870, 600)})
    cmd = ctrl.step(101.0, 300.0, 0.0, 1.0)
    assert cmd.index < 0 and cmd.reason.startswith("no route:") and "not connected" in cmd.reason
    assert ctrl.step(101.0, 300.0, 0.0, 1.5).reason == cmd.reason and not ctrl.ended
    r.update_arena(remove=["wall"])
    assert ctrl.step(101.0, 300.0, 0.0, 2.0).index >= 0


def test_background_replanning_stops_only_while_there_is_no_valid_leg(cache):
    import time

    r = replanner(cache)
    ctrl = r.controller((100.0, 300.0, 0.0), blocking=False)
    x, y = 200.0, 300.0 + 70.0 + 15.0
    cmd = ctrl.step(x, y, 0.0, 0.0)
    assert cmd.index < 0 and cmd.reason.startswith("re-planning") and cmd.replan_s == 0.0
    t, deadline = 0.0, time.monotonic() + 60
    while cmd.index < 0 and time.monotonic() < deadline:
        time.sleep(0.05)
        t += 0.05
        cmd = ctrl.step(x, y, 0.0, t)
    assert cmd.index >= 0 and ctrl.replans == 1 and cmd.replan_s == 0.0


def test_every_waypoint_keeps_an_unchanged_plan_and_recovery_flies_home(cache):
    """The paper's receding horizon re-plans at every waypoint: in an unchanged arena it finds the same
    route and keeps the legs (no solve); simulated runs with the slow profile reach the goal."""
    r = replanner(cache, profile="octoroach_slow")
    ctrl = r.controller((100.0, 300.0, 0.0), blocking=True, replan="every_waypoint")
    # through every waypoint of the plan: each re-plan of the rest finds the same route, keeps its legs
    solved, legs = r.counts["solved"], list(ctrl.legs)
    for k, p in enumerate(legs[:-1]):
        gx, gy = p.leg.goal_world()
        cmd = ctrl.step(gx, gy, p.leg.pose.phi, float(k))
        assert cmd.index >= 0 and cmd.replan_s > 0, cmd  # the rest was re-planned ...
        assert ctrl.legs[ctrl.leg] is legs[k + 1]  # ... and is the same legs
    assert ctrl.replans == 0 and r.counts["rest_replans"] == 0 and r.counts["solved"] == solved
    fixed = SwitchingController([p.leg for p in legs], r.profile)
    true, _ = r.free()
    rng = np.random.default_rng(1)
    ok_replan, ok_fixed = [], []
    for _ in range(12):
        ctrl.reset()
        out = fly_in_arena(ctrl, (100.0, 300.0, 0.0), r.model.sigma, true, 1 / 3, rng, 400.0)
        ok_replan.append(out.success)
        assert out.reason != "touched" or not out.success
        ok_fixed.append(fly_in_arena(fixed, (100.0, 300.0, 0.0), r.model.sigma, true, 1 / 3, rng, 400.0,
                                     end_on_stop=True).success)
    assert sum(ok_replan) >= sum(ok_fixed) and sum(ok_replan) >= 9, (ok_replan, ok_fixed)


def test_the_first_new_leg_is_flown_while_the_others_solve(tmp_path, monkeypatch):
    """A background recovery with two new legs flies the first as soon as its field is solved;
    at its goal the robot Stops (not done) until the rest comes, then flies on from leg 1."""
    import threading
    import time

    import srhc_pde.planning.replanner as replanner_mod

    r = replanner(tmp_path)  # a fresh cache: every new leg is solved
    ctrl = r.controller((100.0, 300.0, 0.0), blocking=False)
    solve, release, calls = replanner_mod._solve_job, threading.Event(), []

    def held_solve(job):  # the second solve of the re-plan waits for the test
        calls.append(job)
        if len(calls) == 2:
            assert release.wait(60)
        return solve(job)

    monkeypatch.setattr(replanner_mod, "_solve_job", held_solve)

    def until(cond, x, y, th, t):
        deadline = time.monotonic() + 60
        cmd = ctrl.step(x, y, th, t)
        while not cond(cmd) and time.monotonic() < deadline:
            time.sleep(0.02)
            t += 0.02
            cmd = ctrl.step(x, y, th, t)
        return cmd, t

    x, y, th = 200.0, 480.0, math.pi  # off the plan: a recovery of two new legs
    cmd = ctrl.step(x, y, th, 0.0)
    assert cmd.index < 0 and cmd.reason.startswith("re-planning")
    cmd, t = until(lambda c: c.index >= 0, x, y, th, 0.0)
    assert cmd.index >= 0 and len(ctrl.legs) == 1 and len(calls) == 2 and not release.is_set()
    assert ctrl.replans == 1 and any("its first leg" in what for _, what in ctrl.events)
    head = ctrl.legs[0]
    gx, gy = head.leg.goal_world()
    cmd = ctrl.step(gx, gy, th, t + 1.0)
    assert cmd.index < 0 and cmd.reason == "waiting for the rest of the re-planned route" and not ctrl.done
    release.set()
    cmd, t = until(lambda c: c.index >= 0, gx, gy, th, t + 1.0)
    assert cmd.index >= 0 and ctrl.leg == 1 and ctrl.legs[0] is head and len(ctrl.legs) > 2
    assert ctrl.replans == 1 and not ctrl.done
    # the same re-plan from the disk cache (a new re-planner): its first leg is given before the
    # others are loaded, and it begins the result
    r.flush()
    again, got = replanner(tmp_path), []
    out = again.recovery((x, y, th), again.plan((100.0, 300.0, 0.0)), 0, first=got.append)
    assert again.counts["solved"] == 0 and len(got) == 1 and got[0] is out[0]


ROOM_RES = (8.0, 16)  # the room leg, coarse: a policy iteration of a few seconds


def test_the_room_horizon_flies_one_best_policy_leg_and_solves_it_once_per_arena(cache):
    r = replanner(cache, horizon="room", resolution=ROOM_RES)
    ctrl = r.controller((100.0, 300.0, 0.0), blocking=True)
    assert len(ctrl.legs) == 1
    room = ctrl.legs[0]
    assert room.leg.field.policy is not None and room.leg.goal_world() == (1100.0, 300.0)
    _, planning = r.free()
    assert abs(room.world.area - planning.area) < 1e-3 * planning.area  # the whole planning free space
    cmd = ctrl.step(100.0, 300.0, 0.0, 0.0)
    assert cmd.index >= 0 and cmd.replan_s == 0.0
    r.flush()
    again = replanner(cache, horizon="room", resolution=ROOM_RES)
    assert again.plan((100.0, 300.0, 0.0))[0].leg.field.g.tobytes() == room.leg.field.g.tobytes()
    assert again.counts["solved"] == 0  # the field and its policy from the disk cache
    assert r.room_leg() is room  # the same arena: the same leg, nothing loaded


def test_the_room_leg_is_replanned_when_the_arena_changes_and_flown_round_the_new_box(cache):
    r = replanner(cache, horizon="room", resolution=ROOM_RES)
    ctrl = r.controller((100.0, 300.0, 0.0), blocking=True)
    old = ctrl.legs[0]
    box = shapely.box(820, 250, 900, 450)
    r.update_arena(add={"box": box})
    cmd = ctrl.step(100.0, 300.0, 0.0, 0.0)  # the change reached the leg being flown: re-planned at once
    assert cmd.index >= 0 and cmd.replan_s > 0 and ctrl.replans == 1
    new = ctrl.legs[0]
    assert new is not old and new.world.intersection(box).area == 0.0
    assert not in_leg(new.leg, 860.0, 350.0)
    ctrl.reset()
    out = fly_in_arena(ctrl, (100.0, 300.0, 0.0), r.model.sigma, lambda: r.free()[0], 1.0 / 3.0,
                       np.random.default_rng(5), 600.0)
    assert out.success, out.reason
    assert not box.buffer(r.inflate).intersects(shapely.LineString(out.path[:, :2]))


def test_a_changed_room_is_flown_on_a_stopgap_leg_while_its_policy_iteration_runs(cache):
    """Background re-plans, ``horizon="room"``: an arena change that needs a new policy iteration
    first publishes the planner's first leg from the pose (quantized ω*, no policy) clear of the
    new box, then the new room leg; a change back to an arena whose room is solved publishes the
    room leg itself (no stopgap)."""
    r = replanner(cache, horizon="room", resolution=ROOM_RES)
    room = r.room_leg()
    box = shapely.box(820, 260, 880, 440)  # not the box of the test above: its room is not solved
    r.update_arena(add={"box": box})
    got = []
    legs = r.recovery((150.0, 300.0, 0.0), [room], 0, first=got.append)
    assert r.counts["stopgaps"] == 1 and len(got) == 1
    stopgap = got[0]
    assert stopgap.leg.field.policy is None and in_leg(stopgap.leg, 150.0, 300.0)
    assert stopgap.world.intersection(box.buffer(r.inflate)).area < 1e-6
    assert len(legs) == 1 and legs[0] is not room and legs[0].leg.field.policy is not None
    assert legs[0].world.intersection(box).area == 0.0
    r.update_arena(remove=["box"])
    got = []
    again = r.recovery((150.0, 300.0, 0.0), legs, 0, first=got.append)
    assert r.counts["stopgaps"] == 1 and got == again and again[0].leg.field.policy is not None
    # the controller flies the stopgap at once, then the room leg once it is solved
    r.update_arena(add={"box2": shapely.box(840, 240, 900, 420)})
    ctrl = r.controller((150.0, 300.0, 0.0), blocking=False)
    assert ctrl.legs[0].leg.field.policy is not None  # planned (blocking) at the start
    box3 = shapely.box(300, 450, 360, 510)
    r.update_arena(add={"box3": box3})
    flew_stopgap, t, deadline = False, 0.0, time.monotonic() + 60.0
    while time.monotonic() < deadline:
        cmd = ctrl.step(150.0, 300.0, 0.0, t)
        if ctrl.partial and ctrl.legs[0].leg.field.policy is None:
            flew_stopgap = flew_stopgap or cmd.index >= 0
        elif ctrl.replans and not ctrl.replanning:
            break
        t += 1.0 / 3.0
        time.sleep(0.02)
    assert flew_stopgap and ctrl.legs[0].leg.field.policy is not None and not ctrl.partial, ctrl.events
    assert ctrl.legs[0].world.intersection(box3).area == 0.0


def test_a_pose_outside_the_room_leg_starts_with_a_recovery_leg_into_it(cache):
    r = replanner(cache, horizon="room", resolution=ROOM_RES)
    room = r.room_leg()
    pose = (300.0, 588.0, -math.pi / 2)  # 12 mm from the top wall, inside the half-width, facing away
    assert r.in_free_space(*pose[:2]) and not in_leg(room.leg, *pose[:2])
    legs = r.recovery(pose, [room], 0)
    assert len(legs) == 2 and legs[1] is room
    assert in_leg(legs[0].leg, *pose[:2]) and in_leg(room.leg, *legs[0].leg.goal_world())
    assert r.plan(pose)[1] is room


def test_an_unknown_horizon_is_refused(cache):
    with pytest.raises(ArenaError, match="horizon must be one of legs, room"):
        replanner(cache, horizon="rooms")
