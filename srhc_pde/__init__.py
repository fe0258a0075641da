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

# the numpy-only core loads eagerly; the robot runtime imports the package without scipy,
# pyamg, meshio or matplotlib, so names from heavier modules load on first use.
from .core.domain import Domain, GoalDisc
from .core.errors import (
    DomainError,
    FieldFileError,
    GridError,
    HeadingResolutionWarning,
    MissionError,
    ModelError,
    SolverError,
    SrhcError,
)
from .core.field import Field, FieldKind
from .core.geometry import Pose, Region
from .core.grid import Grid, NodeLabel
from .core.model import DubinsModel
from .core.patch import GoalPatch
from .core.resources import package_version

_LAZY = {
    "load_domain": "formats.domainfile",
    "export_vtk": "formats.vtk",
    "solve_field": "numerics.fieldsolve",
    "add_goal_patch": "numerics.fieldsolve",
    "default_resolution": "numerics.fieldsolve",
    "load_mission": "missions.mission",
    "Mission": "missions.mission",
    "load_profile": "core.commands",
    "RobotProfile": "core.commands",
    "SwitchingController": "core.controller",
    "Command": "core.controller",
    "Leg": "core.legs",
    "hit_probability_mc": "montecarlo.fieldestimate",
    "simulate_mission": "montecarlo.missionsim",
    "closed_loop_field": "numerics.closedloop",
    "extrapolated_success": "numerics.closedloop",
    "wilson_interval": "montecarlo.statistics",
    "evaluate_mission": "missions.evaluation",
    "write_mission": "missions.mission",
    "relocated_mission_text": "missions.mission",
    "Bundle": "core.bundle",
    "BundleError": "core.bundle",
    "PlanSettings": "planning.planner",
    "PlanError": "planning.planner",
    "identify": "lab.identify",
    "read_lab_logs": "lab.readers",
    "best_policy": "numerics.policy",
    "load_bundle": "core.bundle",
    "load_arena": "planning.arena",
    "Arena": "planning.arena",
    "plan_mission": "planning.planner",
    "plan_route": "planning.planner",
    "Replanner": "planning.replanner",
    "fly_in_arena": "montecarlo.arenarun",
}


def __getattr__(name):
    if name in _LAZY:
        value = getattr(_import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'srhc_pde' has no attribute {name!r}")

__version__ = package_version()

__all__ = [
    "__version__",
    "Domain",
    "GoalDisc",
    "load_domain",
    "export_vtk",
    "DubinsModel",
    "Field",
    "FieldKind",
    "Grid",
    "NodeLabel",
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
    "Command",
    "Leg",
    "hit_probability_mc",
    "simulate_mission",
    "closed_loop_field",
    "extrapolated_success",
    "wilson_interval",
    "evaluate_mission",
    "write_mission",
    "relocated_mission_text",
    "Bundle",
    "BundleError",
    "PlanSettings",
    "PlanError",
    "identify",
    "read_lab_logs",
    "best_policy",
    "load_bundle",
    "load_arena",
    "Arena",
    "plan_mission",
    "plan_route",
    "Replanner",
    "fly_in_arena",
    "SrhcError",
    "DomainError",
    "FieldFileError",
    "GridError",
    "MissionError",
    "ModelError",
    "SolverError",
    "HeadingResolutionWarning",
]
