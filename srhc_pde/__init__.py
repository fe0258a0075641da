"""srhc_pde: stochastic receding horizon control with PDE-computed fields.

The public API: load a domain, choose a model, solve the field, evaluate or save it; load a
mission and fly its controller::

    import srhc_pde
    domain = srhc_pde.load_domain("straight")          # a built-in name or a TOML file
    field = srhc_pde.solve_field(domain, srhc_pde.DubinsModel(v=20.0, sigma=0.25))
    field.probability([[0.0, 0.0, 0.0]]), field.omega([[0.0, 0.0, 0.0]])
    mission = srhc_pde.load_mission("wall_course")
    controller = srhc_pde.SwitchingController.from_mission(mission)
    controller.step(0.0, 0.0, 0.0, t=0.0)
"""

from importlib import import_module as _import_module
from importlib import metadata as _metadata

# numpy-only modules load eagerly; the robot runtime imports the package without scipy,
# pyamg, meshio or matplotlib, so names from heavier modules load on first use.
from .domain import Domain, GoalDisc, load_domain
from .errors import (
    DomainError,
    FieldFileError,
    GridError,
    HeadingResolutionWarning,
    ModelError,
    SolverError,
    SrhcError,
)
from .field import Field
from .geometry import Pose, Region
from .grid import Grid
from .model import DubinsModel
from .patch import GoalPatch

_LAZY = {
    "solve_field": "pipeline",
    "add_goal_patch": "pipeline",
    "default_resolution": "pipeline",
    "load_mission": "mission",
    "Mission": "mission",
    "load_profile": "commands",
    "RobotProfile": "commands",
    "SwitchingController": "controller",
    "Leg": "legs",
    "hit_probability_mc": "montecarlo",
    "simulate_mission": "closedloop",
    "closed_loop_field": "closedloop",
    "best_policy": "policy",
    "load_bundle": "bundle",
    "load_arena": "arena",
    "Arena": "arena",
    "plan_mission": "planner",
    "plan_route": "planner",
}


def __getattr__(name):
    if name in _LAZY:
        value = getattr(_import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'srhc_pde' has no attribute {name!r}")

try:
    __version__ = _metadata.version("srhc-pde")
except _metadata.PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0+unknown"

__all__ = [
    "__version__",
    "Domain",
    "GoalDisc",
    "load_domain",
    "DubinsModel",
    "Field",
    "Grid",
    "Pose",
    "Region",
    "solve_field",
    "add_goal_patch",
    "GoalPatch",
    "default_resolution",
    "load_mission",
    "Mission",
    "load_profile",
    "RobotProfile",
    "SwitchingController",
    "Leg",
    "hit_probability_mc",
    "simulate_mission",
    "closed_loop_field",
    "best_policy",
    "load_bundle",
    "load_arena",
    "Arena",
    "plan_mission",
    "plan_route",
    "SrhcError",
    "DomainError",
    "FieldFileError",
    "GridError",
    "ModelError",
    "SolverError",
    "HeadingResolutionWarning",
]
