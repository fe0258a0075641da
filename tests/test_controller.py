"""The switching controller: frames, leg switches, Stop with a reason, the vectorized commands."""


import numpy as np
import pytest

from srhc_pde.core.controller import SwitchingController
from srhc_pde.core.geometry import Pose
from srhc_pde.core.legs import Leg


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


def test_step_gives_the_vectorized_commands(controller):
    """The scalar control-loop path and the vectorized one (Monte Carlo) give the same commands."""
    c = controller
    rng = np.random.default_rng(3)
    q = np.column_stack([rng.uniform(-20, 170, 200), rng.uniform(-40, 40, 200), rng.uniform(-3, 3, 200)])
    idx = c.command_indices(0, q)
    for qi, ii in zip(q, idx):
        c.reset()
        assert c.step(*qi, 0.0).index == ii
