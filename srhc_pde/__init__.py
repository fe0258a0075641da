"""srhc_pde: stochastic receding horizon control with PDE-computed fields.

The public API: load a domain, choose a model, solve the field, evaluate or save it::

    import srhc_pde
    domain = srhc_pde.load_domain("meshes/straight.toml")
    field = srhc_pde.solve_field(domain, srhc_pde.DubinsModel(v=20.0, sigma=0.25))
    field.probability([[0.0, 0.0, 0.0]]), field.omega([[0.0, 0.0, 0.0]])
"""

from importlib import metadata as _metadata

from .domain import Domain, GoalDisc, load_domain
from .errors import DomainError, FieldFileError, GridError, ModelError, SolverError, SrhcError
from .field import Field
from .geometry import Pose, Region
from .grid import Grid
from .model import DubinsModel
from .pipeline import default_resolution, solve_field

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
    "default_resolution",
    "SrhcError",
    "DomainError",
    "FieldFileError",
    "GridError",
    "ModelError",
    "SolverError",
]
