"""Planning from an arena: map_server reading, the path, waypoints, leg domains, errors, the CLI."""

import json
import math

import numpy as np
import pytest
import shapely
from conftest import MESHES
from PIL import Image

from srhc_pde.cli import main
from srhc_pde.core.controller import SwitchingController
from srhc_pde.missions.mission import load_mission
from srhc_pde.montecarlo.statistics import wilson_interval
from srhc_pde.planning.arena import Arena, ArenaError, load_arena
from srhc_pde.planning.planner import PlanError, PlanSettings, plan_mission, plan_route
from validation.arenas import REQUESTS, SLALOM, wall_course_arena, write_room_map, write_slalom


@pytest.fixture()
def slalom(tmp_path):
    return load_arena(write_slalom(tmp_path))


def write_map(tmp_path, **options):
    return write_room_map(tmp_path, **options)


@pytest.mark.parametrize("negate", [0, 1])
def test_map_server_geometry(tmp_path, negate):
    """Origin, resolution, negate, thresholds and row order against the map's known geometry (the
    slalom room at 5 mm/pixel, origin (-0.1, 0.2) m, a grey unknown patch at 100..150, 400..450 mm)."""
    arena = load_arena(write_map(tmp_path, negate=negate))
    ox, oy = -100.0, 200.0  # the origin in mm: room (0, 0) is world (-100, 200)

    def world(x, y):
        return np.array([[x + ox, y + oy]])

    assert arena.contains(world(50, 300))[0] and arena.contains(world(600, 50))[0]
    for occupied in ((270, 250), (500, 550), (730, 100), (125, 425)):  # obstacles and the unknown patch
        assert not arena.contains(world(*occupied))[0], occupied
        assert arena.occupied(world(*occupied))[0]
    # row order: the middle obstacle hangs from the top wall (y 100..600), so y = 50 is free beside it
    assert arena.contains(world(500, 50))[0] and not arena.contains(world(500, 150))[0]
    x0, y0, x1, y1 = arena.bounds
    assert x0 == pytest.approx(ox + 5, abs=2.5) and y1 == pytest.approx(oy + 595, abs=2.5)
    expected = 990 * 590 - 3 * 40 * 500 - 50 * 50  # inside the 5 mm walls, less obstacles and unknown
    assert arena.free.area == pytest.approx(expected, rel=0.03)
    # never a wall moved into free space: the simplified free space covers no occupied pixel centre
    xs, ys = np.meshgrid(np.arange(ox + 2.5, ox + 1000, 5.0), np.arange(oy + 2.5, oy + 600, 5.0))
    centres = np.column_stack([xs.ravel(), ys.ravel()])
    assert not np.any(arena.contains(centres) & arena.occupied(centres))


def test_map_thresholds_count_unknown_as_occupied(tmp_path):
    """With free_thresh above the grey patch's occupancy (50/255 = 0.196) the patch becomes free."""
    strict = load_arena(write_map(tmp_path, name="a"))
    loose = load_arena(write_map(tmp_path, name="b", free_thresh=0.3))
    p = np.array([[125 - 100.0, 425 + 200.0]])
    assert not strict.contains(p)[0] and loose.contains(p)[0]


@pytest.mark.parametrize("old,new,needle", [
    ("resolution: 0.005\n", "", "missing key 'resolution'"),
    ("image: room.pgm", "image: none.pgm", "key 'image'"),
    ("image: room.pgm", "image: junk.pgm", "cannot read image"),
    ("image: room.pgm", "image: black.pgm", "no free pixels"),
    ("origin: [-0.1, 0.2, 0.0]", "origin: [0, 0, 0.5]", "yaw"),
    ("resolution: 0.005", "resolution: fine", "'resolution' must be a number"),
    ("origin: [-0.1, 0.2, 0.0]", "origin: [1.0e+300, 0.2, 0.0]", "beyond what a pixel's size resolves"),
])
def test_map_errors(tmp_path, old, new, needle):
    toml = write_map(tmp_path)
    (tmp_path / "junk.pgm").write_bytes(b"P5 not an image")
    Image.fromarray(np.zeros((20, 20), np.uint8)).save(tmp_path / "black.pgm")
    yaml_path = tmp_path / "room.yaml"
    yaml_path.write_text(yaml_path.read_text().replace(old, new))
    with pytest.raises(ArenaError, match=needle) as exc:
        load_arena(toml)
    assert "room.yaml" in str(exc.value)


def _samples(domain, step=3.0):
    x0, y0, x1, y1 = domain.region.bounds
    xs, ys = np.meshgrid(np.arange(x0, x1, step), np.arange(y0, y1, step))
    p = np.column_stack([xs.ravel(), ys.ravel()])
    return p[domain.contains(p)]


def check_plan(plan, settings=PlanSettings()):
    arena = plan.arena
    # the path: inside the free space with the clearance it was planned with, but for the stubs that
    # join a start or goal nearer the walls, which keep that end's own clearance
    def clearance(path):
        pts = np.vstack([np.linspace(a, b, 50) for a, b in zip(path[:-1], path[1:])])
        assert arena.contains(pts).all()
        return shapely.distance(arena.free.boundary, shapely.points(pts)).min()

    ends = min(arena.distance_to_walls(plan.path[0]), arena.distance_to_walls(plan.path[-1]))
    assert clearance(plan.path) >= min(plan.clearance_mm, 0.95 * ends) - 1e-6
    if len(plan.path) > 3:
        assert clearance(plan.path[1:-1]) >= plan.clearance_mm - 1e-6
    # waypoints: start and goal at the ends, more than 2 epsilon apart, legs no longer than allowed
    wp = plan.waypoints
    assert np.allclose(wp[0], plan.start[:2]) and np.allclose(wp[-1], plan.goal)
    gaps = np.hypot(*np.diff(wp, axis=0).T)
    assert gaps.min() > 2 * settings.goal_radius_mm and gaps.max() <= settings.max_leg_mm + 1e-6
    # domains: inside the free space, holding both goal discs, never reaching an obstacle
    for i, dom in enumerate(plan.domains):
        poly = shapely.Polygon(dom.region.outer, list(dom.region.holes))
        assert arena.free.buffer(1e-6).covers(poly), i
        for c in (wp[i + 1],) + ((wp[i],) if i else ()):
            assert dom.region.distance_to_boundary(np.array([c]))[0] > settings.goal_radius_mm
            assert dom.contains(np.array([c]))[0]
        if arena.occupied is not None:
            assert not arena.occupied(_samples(dom)).any(), f"leg {i} reaches an occupied pixel"


def test_slalom_plan(slalom):
    plan = plan_route(slalom, (60.0, 300.0, 0.0), (940.0, 300.0))
    check_plan(plan)
    assert plan.clearance_mm == 45.0  # the 100 mm gaps allow at most 50
    assert 8 <= len(plan.domains) <= 20
    # the slalom: the path passes above the first and third obstacles and below the second
    xs = plan.path[:, 0]
    assert plan.path[np.argmin(np.abs(xs - 270)), 1] > 500 and plan.path[np.argmin(np.abs(xs - 500)), 1] < 100
    again = plan_route(slalom, (60.0, 300.0, 0.0), (940.0, 300.0))
    assert np.array_equal(again.waypoints, plan.waypoints)  # deterministic


def test_map_plan_stays_in_free_pixels(tmp_path):
    arena = load_arena(write_map(tmp_path))
    plan = plan_route(arena, *REQUESTS["slalom_map"])
    check_plan(plan)


def test_wall_course_arena_plan():
    plan = plan_route(wall_course_arena(), *REQUESTS["wall_course"])
    check_plan(plan)
    assert plan.clearance_mm >= 45.0  # the course is 100 mm wide: the path keeps to its middle


def test_open_floor_legs_take_standard_shapes_and_use_the_room():
    """Legs in open floor are one rectangle in their own frame (one field for all), wherever and in
    whichever direction they lie; near a wall the domain is clipped but still uses the room."""
    room = Arena("open", shapely.box(0, 0, 2000, 1000))
    settings = PlanSettings()
    a = plan_route(room, (100.0, 500.0, 0.0), (1900.0, 500.0))
    b = plan_route(room, (150.0, 300.0, 0.0), (1850.0, 850.0))  # moved and turned
    check_plan(a), check_plan(b)
    for plan in (a, b):
        shapes = {leg.domain.digest() for leg in plan.legs[:-1]}
        assert len(shapes) == 1 and plan.legs[0].domain.name == f"corridor-{settings.leg_width_mm:g}x200"
        wide = plan.legs[0].domain.region
        assert np.ptp(wide.outer[:, 1]) == settings.leg_width_mm  # the full width: wider than the canonical 100 mm
    assert a.legs[0].domain.digest() == b.legs[0].domain.digest()
    # along a wall: clipped to the free space, a shape of its own, still holding both goal discs
    c = plan_route(room, (100.0, 60.0, 0.0), (1900.0, 60.0))
    check_plan(c)
    assert c.legs[0].domain.digest() != a.legs[0].domain.digest()
    assert np.ptp(c.domains[0].region.outer[:, 1]) == pytest.approx(60.0 + settings.leg_width_mm / 2, abs=0.51)  # simplified inwards by <= 0.5 mm
    # planned twice, a clipped leg hashes alike (its leg-frame vertices are rounded)
    assert [leg.domain.digest() for leg in plan_route(room, (100.0, 60.0, 0.0), (1900.0, 60.0)).legs] == \
        [leg.domain.digest() for leg in c.legs]


def test_inflate_and_errors(slalom):
    with pytest.raises(PlanError, match=r"the start \(1200, 300\) mm is outside the arena's walls \(200.0 mm from"):
        plan_route(slalom, (1200.0, 300.0, 0.0), (940.0, 300.0))
    with pytest.raises(PlanError, match=r"the start \(270, 200\) mm is inside an obstacle \(20.0 mm from the free"):
        plan_route(slalom, (270.0, 200.0, 0.0), (940.0, 300.0))
    with pytest.raises(PlanError, match=r"the goal \(990, 300\) mm is within 20 mm \(the robot's half-width, "
                                        r"--inflate\) of a wall or obstacle \(10.0 mm away\)"):
        plan_route(slalom.inflated(20.0), (60.0, 300.0, 0.0), (990.0, 300.0))
    # a gap that inflating closes is named with its true width, not "not connected"
    with pytest.raises(PlanError, match=r"gap too narrow for the robot: 100 mm wide near \(\d+, \d+\) mm, closed by "
                                        r"inflating 55 mm each side"):
        plan_route(slalom.inflated(55.0), (100.0, 300.0, 0.0), (900.0, 300.0))
    with pytest.raises(PlanError, match=r"the goal \(990, 300\) mm is 10.0 mm from the nearest wall"):
        plan_route(slalom, (60.0, 300.0, 0.0), (990.0, 300.0))
    # inflated by 10 mm the gaps are 80 mm wide: a plan with clearance 35 mm; by 20 mm (60 mm gaps) a
    # path with clearance 25 mm exists but no leg longer than 2 epsilon turns the corner inside it
    check_plan(plan_route(slalom.inflated(10.0), (80.0, 300.0, 0.0), (920.0, 300.0)))
    with pytest.raises(PlanError, match=r"no leg fits from \(216, 530\) mm"):
        plan_route(slalom.inflated(20.0), (80.0, 300.0, 0.0), (920.0, 300.0))
    with pytest.raises(PlanError, match=r"gap narrower than the robot needs: (39|40) mm wide near \((2[4-9]\d|3\d\d), 5[4-6]\d\)"):
        plan_route(slalom.inflated(30.0), (80.0, 300.0, 0.0), (920.0, 300.0))
    walled = shapely.box(0, 0, 1000, 600).difference(shapely.box(480, 0, 520, 600))
    closed = type(slalom)("closed", walled)
    with pytest.raises(PlanError, match="not connected to the start"):
        plan_route(closed, (100.0, 300.0, 0.0), (900.0, 300.0))
    with pytest.raises(ArenaError, match="leaves no free space"):
        slalom.inflated(400.0)


def test_plan_mission_is_a_mission_the_controller_flies(slalom):
    mission = plan_mission(slalom, (60.0, 300.0, 0.0), (940.0, 300.0), profile="octoroach", inflate=0,
                           resolution=(4.0, 16))
    plan = plan_route(slalom, (60.0, 300.0, 0.0), (940.0, 300.0))
    assert len(mission.legs) >= 8 and np.allclose(mission.waypoints, plan.waypoints, atol=1e-9)
    # each leg in its own frame: x along the chord
    chords = np.diff(plan.waypoints, axis=0)
    assert np.allclose([leg.pose.phi for leg in mission.legs], np.arctan2(chords[:, 1], chords[:, 0]))
    ctrl = SwitchingController.from_mission(mission)
    cmd = ctrl.step(60.0, 300.0, math.radians(30.0), 0.0)
    assert cmd.index >= 0 and cmd.leg == 0


def test_cli_plan_then_mission_files(tmp_path, capsys):
    arena = tmp_path / "slalom.toml"
    arena.write_text(SLALOM)
    out = tmp_path / "plan"
    argv = ["plan", str(arena), "--start", "60", "300", "0", "--goal", "940", "300", "-o", str(out), "--inflate", "0", "--h", "4",
            "--n-theta", "16", "--runs", "60", "--cache", str(tmp_path / "cache"), "--mcap"]
    assert main(argv) == 0
    doc = json.loads((out / "plan.json").read_text())
    assert doc["montecarlo"]["runs"] == 60
    assert (out / "plan.mcap").read_bytes()[:8] == b"\x89MCAP0\r\n" and doc["mcap_s"] > 0
    # the chained PDE (continuous feedback) against the plan's own Monte Carlo at 3 Hz: not below its
    # 99 % interval (feedback at 3 Hz does a little worse than continuous, so not above is not asked)
    low, _ = wilson_interval(round(doc["montecarlo"]["success"] * 60), 60, 0.99)
    assert doc["pde_mission_success"] >= low, (doc["pde_mission_success"], low)
    assert doc["montecarlo"]["recorded_samples_outside_free_space"] == 0
    assert (out / "plan.png").read_bytes()[:4] == b"\x89PNG"
    mission = load_mission(out / "mission.toml")  # what `srhc-pde mission` and `export` read
    assert len(mission.legs) == len(doc["legs"]) and mission.resolution == (4.0, 16)
    assert main(["export", str(out / "mission.toml"), "-o", str(out / "bundle.npz"), "--cache",
                 str(tmp_path / "cache")]) == 0
    capsys.readouterr()
    assert main(["plan", str(arena), "--start", "1200", "300", "0", "--goal", "940", "300", "-o",
                 str(tmp_path / "bad")]) == 2
    assert "outside the arena's walls" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()


def test_mesh_arena(tmp_path):
    """An arena from a mesh file (any meshio format, as for domains): the straight leg's mesh."""
    (tmp_path / "a.toml").write_text(f'name = "box"\n[boundary]\nmesh = "{MESHES / "straight.msh"}"\n')
    arena = load_arena(tmp_path / "a.toml")
    assert arena.free.area == pytest.approx(260 * 100)
    check_plan(plan_route(arena, (0.0, 0.0, 0.0), (200.0, 0.0)))


def test_field_solves_on_a_dask_cluster(tmp_path, slalom):
    """The planned mission's fields solved on a local Dask cluster equal the in-process solves."""
    distributed = pytest.importorskip("distributed")
    from srhc_pde.core.field import Field
    from srhc_pde.missions.cache import field_cache_path
    from srhc_pde.missions.fields import solve_mission_fields

    mission = plan_mission(slalom, (60.0, 300.0, 0.0), (290.0, 560.0), inflate=0, resolution=(5.0, 16))
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  host="127.0.0.1") as cluster:
        remote = solve_mission_fields(mission, scheduler=cluster.scheduler_address, cache_dir=tmp_path / "a")
    local = solve_mission_fields(mission, workers=1, cache_dir=tmp_path / "b")
    assert set(remote) == set(local) and not any(v["cached"] for v in remote.values())
    for leg in mission.legs:
        a, b = (Field.load(field_cache_path(leg.domain, mission.model, 5.0, 16, tmp_path / c)) for c in "ab")
        assert np.max(np.abs(a.g - b.g)) < 1e-9  # the same solve to the solver tolerance (BLAS threads differ)
    again = solve_mission_fields(mission, workers=1, cache_dir=tmp_path / "b")
    assert all(v["cached"] and v["total_s"] is None for v in again.values())


@pytest.mark.slow
def test_planned_slow_profile_mission_success_matches_its_monte_carlo(tmp_path, slalom):
    """Where the prediction has teeth (the slow-turning profile, success about 0.1): the chained
    closed-loop PDE of a planned 13-leg mission inside the 99 % interval of 1000 Monte Carlo runs of
    the same controller with continuous feedback (measured: PDE 0.0998, Monte Carlo 0.094
    [0.073, 0.121] at h = 4 mm, 16 headings)."""
    from srhc_pde.missions.evaluation import mission_success_pde
    from srhc_pde.missions.mission import leg_starts
    from srhc_pde.montecarlo.missionsim import simulate_mission

    mission = plan_mission(slalom, (60.0, 300.0, 0.0), (940.0, 300.0), profile="octoroach_slow", inflate=0,
                           resolution=(4.0, 16))
    legs = mission.controller_legs(cache_dir=tmp_path)
    p = mission_success_pde(legs, mission.profile, mission.model, leg_starts(mission, legs)[0])
    mc = simulate_mission(SwitchingController(legs, mission.profile), legs, mission.model, mission.start, 1000,
                          hold_s=None, seed=0, workers=2)
    low, high = wilson_interval(round(mc.p * 1000), 1000, 0.99)
    assert 0.02 < p < 0.5 and low <= p <= high, (p, mc.p, low, high)


def test_plan_checks_every_argument_first_and_writes_its_files_whole(tmp_path, capsys):
    """A bad --h fails before any work and leaves OUT as it was; a good plan writes its own files
    into OUT beside what the user keeps there (an eval/ folder, a bundle) and removes nothing."""
    arena = write_slalom(tmp_path)
    out = tmp_path / "plan"
    args = ["plan", str(arena), "--start", "60", "300", "0", "--goal", "940", "300", "-o", str(out), "--inflate", "0", "--runs", "20",
            "--n-theta", "16", "--cache", str(tmp_path / "cache")]
    for bad, needle in ((["--h", "-1"], "h must be"), (["--h", "50"], "goal radius"), (["--runs", "0"], "runs")):
        assert main(args + bad) == 2
        err = capsys.readouterr().err
        assert needle in err and err.count("\n") == 1, err
        assert not out.exists() and not list(tmp_path.glob(".plan.*")), "nothing written, no scratch left"
    (out / "eval").mkdir(parents=True)
    (out / "eval" / "summary.md").write_text("mine")
    (out / "bundle.npz").write_bytes(b"mine")
    assert main(args + ["--h", "4"]) == 0
    capsys.readouterr()
    assert {p.name for p in out.iterdir()} == {"eval", "bundle.npz", "mission.toml", "profile.toml", "legs",
                                               "plan.png", "plan.json"}
    assert (out / "eval" / "summary.md").read_text() == "mine" and (out / "bundle.npz").read_bytes() == b"mine"
    doc = json.loads((out / "plan.json").read_text())
    assert doc["mission_file"] == str(out / "mission.toml") and load_mission(out / "mission.toml").legs
    assert not list(tmp_path.glob(".plan.*"))



def test_the_robot_half_width_keeps_plans_off_walls_by_default():
    """A 60 mm door is no route for the OctoRoACH (about 60 mm wide): the profile's half-width
    (30 mm) inflates the arena by default; inflate=0 plans for the tracked point as the paper does."""
    from srhc_pde.core.commands import load_profile

    assert load_profile("octoroach").half_width_mm == 30.0 == load_profile("octoroach_slow").half_width_mm
    wall = shapely.box(480, 0, 520, 600).difference(shapely.box(470, 270, 530, 330))  # a 60 mm door at y = 300
    door = Arena("door", shapely.box(0, 0, 1000, 600).difference(wall))
    with pytest.raises(PlanError, match=r"gap too narrow for the robot: 60 mm wide .* inflating 30 mm each side"):
        plan_mission(door, (100.0, 300.0, 0.0), (900.0, 300.0))
    mission = plan_mission(door, (100.0, 300.0, 0.0), (900.0, 300.0), inflate=0, resolution=(4.0, 16))
    assert len(mission.legs) >= 4
    # with room for the body, the legs keep the tracked point 30 mm off the walls
    roomy = Arena("roomy", shapely.box(0, 0, 1000, 600))
    plan = plan_route(roomy.inflated(30.0), (100.0, 300.0, 0.0), (900.0, 100.0))
    for dom in plan.domains:
        poly = shapely.Polygon(dom.region.outer)
        assert roomy.free.boundary.distance(poly) >= 30.0 - 1e-6
