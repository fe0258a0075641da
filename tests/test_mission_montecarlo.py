"""The mission Monte Carlo flies exactly the switching controller: leg switches, exits, run by run."""

import math

import numpy as np
import pytest
from conftest import MESHES

from srhc_pde.montecarlo.missionsim import simulate_mission, switch_legs
from srhc_pde.core.commands import load_profile
from srhc_pde.core.controller import SwitchingController
from srhc_pde.core.geometry import Pose
from srhc_pde.core.legs import Leg
from srhc_pde.montecarlo.paths import advance

#: heading change at the end of each canonical leg (degrees)
TURN = {"straight": 0.0, "left": 90.0, "right": -90.0}


@pytest.fixture(scope="module")
def profile():
    return load_profile(MESHES / "profiles" / "octoroach.toml")


def chained_legs(fields, names, start=(0.0, 0.0, 0.0)):
    """Legs placed as a mission file chains them: each at the previous goal centre, heading on."""
    legs, x, y, phi = [], start[0], start[1], start[2]
    for i, n in enumerate(names):
        leg = Leg(fields[n], Pose(x, y, phi), f"{i}:{n}")
        legs.append(leg)
        x, y = leg.goal_world()
        phi += math.radians(TURN[n])
    return legs


def test_two_groups_switching_in_one_update_each_advance_one_leg(coarse_fields):
    """One run inside goal 0 and one inside goal 1 at the same pose update: each moves on by one
    leg (the old loop moved the first group twice, out of leg 2's domain)."""
    legs = chained_legs(coarse_fields, ["straight"] * 4)
    leg = np.array([0, 1])
    q = np.array([[200.0, 0.0, 0.0], [199.0, 1.0, 0.1]])  # both at their leg's goal centre
    done = switch_legs(legs, leg, q, np.array([0, 1]))
    assert leg.tolist() == [1, 2] and not done.any()
    assert np.allclose(q, [[0.0, 0.0, 0.0], [-1.0, 1.0, 0.1]])  # the previous goal is the new origin
    for li, qi in zip(leg, q):
        assert legs[li].field.domain.contains(qi[None, :2])[0]


def test_switches_chain_through_consecutive_goals_and_stop_at_the_final_goal(coarse_fields):
    """A pose inside goal i and goal i + 1 at once switches twice, as the controller does; a pose
    inside the final goal is done."""
    s = coarse_fields["straight"]
    legs = [Leg(s, Pose(0.0, 0.0, 0.0)), Leg(s, Pose(5.0, 0.0, 0.0)), Leg(s, Pose(300.0, 0.0, 0.0))]
    leg = np.array([0, 2])
    q = np.array([[201.0, 0.0, 0.0], [200.0, 0.0, 0.0]])
    done = switch_legs(legs, leg, q, np.array([0, 1]))
    assert done.tolist() == [False, True] and leg.tolist() == [2, 2]
    ctrl = SwitchingController(legs, load_profile(MESHES / "profiles" / "octoroach.toml"))
    ctrl.step(201.0, 0.0, 0.0, 0.0)
    assert ctrl.leg == 2


def test_a_run_outside_its_domain_ends_as_a_failure_at_once(coarse_fields, model, profile):
    f = coarse_fields["straight"]
    q = np.array([[100.0, 80.0, 0.0], [100.0, 0.0, math.pi / 2], [400.0, 0.0, 0.0]])
    rng = np.random.default_rng(0)
    _, res, taken = advance(q, np.zeros(3), np.full(3, 20.0), model, 33, 0.01, rng, f.domain)
    assert res.tolist() == [0, -1, 0] and taken.tolist() == [0, 33, 0]
    legs = chained_legs(coarse_fields, ["straight", "straight"])
    runs = simulate_mission(SwitchingController(legs, profile), legs, model, (0.0, 200.0, 0.0), 20, seed=1)
    assert not runs.success.any() and np.all(runs.time_s == 0.0) and runs.undecided == 0


def reference_missions(legs, profile, model, start, n, dt, hold_s, t_max, seed):
    """Slow reference: one SwitchingController per run, stepped pose by pose on world poses; the
    same heading noise as the chunked simulator (one (n, K) draw per pose update, row = run)."""
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(0,)))
    hold = max(1, int(round(hold_s / dt)))
    n_steps = int(math.ceil(t_max / dt))
    ctrls = [SwitchingController(legs, profile) for _ in range(n)]
    world = np.tile(np.asarray(start, float), (n, 1))
    status = np.full(n, -1)
    t_end = np.full(n, np.nan)
    step = 0
    while step < n_steps and np.any(status < 0):
        todo = {}
        for r in np.flatnonzero(status < 0):
            c = ctrls[r].step(*world[r], step * dt)
            if c.done:
                status[r], t_end[r] = 1, step * dt
            elif c.index < 0:
                assert "outside the domain" in c.reason, c.reason
                status[r], t_end[r] = 0, step * dt
            else:
                todo[r] = (c.index, c.leg)
        K = min(hold, n_steps - step)
        noise = rng.standard_normal((n, K), dtype=np.float32)
        for r, (idx, li) in todo.items():
            leg = legs[li]
            ql, res, taken = advance(leg.pose.to_local(world[r:r + 1]), profile.rates[idx:idx + 1],
                                     profile.speeds[idx:idx + 1], model, K, dt, rng, leg.field.domain,
                                     goal=li == len(legs) - 1, noise=noise[r:r + 1])
            world[r] = leg.pose.to_world(ql)[0]
            if res[0] >= 0:
                status[r], t_end[r] = res[0], (step + taken[0]) * dt
        step += K
    legs_done = np.array([len(legs) if s == 1 else c.leg for s, c in zip(status, ctrls)])
    return status == 1, legs_done, t_end


@pytest.mark.parametrize("name", ["octoroach", "octoroach_slow"])
def test_vectorized_mission_equals_the_controller_run_by_run(coarse_fields, model, name):
    """A nine-leg mission with turns both ways at 3 Hz: the chunked simulator and a loop of
    SwitchingController.step over the same random numbers agree on every run's outcome, legs
    completed and end time. With the default profile every run succeeds, at times spread over
    many pose updates (so runs switch legs at different updates); the slow-turning one fails
    runs on many different legs."""
    profile = load_profile(MESHES / "profiles" / f"{name}.toml")
    names = ["straight", "left", "right", "straight", "left", "right", "straight", "left", "straight"]
    legs = chained_legs(coarse_fields, names)
    ctrl = SwitchingController(legs, profile)
    n, t_max = 48, 200.0
    fast = simulate_mission(ctrl, legs, model, (0.0, 0.0, 0.0), n, hold_s=1 / 3, t_max=t_max, seed=7, chunk=n)
    success, legs_done, t_end = reference_missions(legs, profile, model, (0.0, 0.0, 0.0), n, 0.01, 1 / 3, t_max, 7)
    if name == "octoroach":
        assert success.all() and np.ptp(t_end) > 3.0, t_end
    else:
        assert 0.0 < fast.p < 0.8 and len(np.unique(legs_done)) >= 4, (fast.p, legs_done)
    assert np.array_equal(fast.success, success)
    assert np.array_equal(fast.legs_done, legs_done), (fast.legs_done, legs_done)
    assert np.allclose(fast.time_s, t_end, equal_nan=True)
    assert fast.undecided == int(np.sum(~success & np.isnan(t_end)))
