"""VTK export of fields for ParaView (meshio)."""

from __future__ import annotations

from pathlib import Path

import meshio
import numpy as np

from ..core.errors import FieldFileError
from ..core.field import Field
from ..core.files import atomic_write

__all__ = ["export_vtk"]


def export_vtk(field: Field, path) -> Path:
    """Write ``field`` as a VTK unstructured grid (``.vtu``) for ParaView.

    Points are (x mm, y mm, θ in degrees): the heading is the third axis, with the θ = 360°
    layer repeated so the cells close around the circle. Point data: ``g``, ``omega``, ``label``.
    """
    gr = field.grid
    nt1 = gr.n_theta + 1
    X, Y, T = np.meshgrid(gr.x, gr.y, np.degrees(np.append(gr.theta, 2 * np.pi)), indexing="ij")
    pts = np.column_stack([X.ravel(), Y.ravel(), T.ravel()])

    def wrap(a):
        return np.concatenate([a, a[..., :1]], axis=-1).ravel()

    nid = np.arange(gr.nx * gr.ny * nt1).reshape(gr.nx, gr.ny, nt1)
    c = nid[:-1, :-1, :-1]
    hexes = np.stack(
        [c, nid[1:, :-1, :-1], nid[1:, 1:, :-1], nid[:-1, 1:, :-1],
         nid[:-1, :-1, 1:], nid[1:, :-1, 1:], nid[1:, 1:, 1:], nid[:-1, 1:, 1:]], axis=-1
    ).reshape(-1, 8)
    lab = np.broadcast_to(field.labels[:, :, None], gr.shape)
    data = {"g": wrap(field.g), "omega": wrap(field.omega_nodes), "label": wrap(lab).astype(np.int32)}
    if field.policy is not None:
        data["command"] = wrap(field.policy).astype(np.int32)
    mesh = meshio.Mesh(pts, [("hexahedron", hexes)], point_data=data)
    path = Path(path)
    suffix = path.suffix or ".vtu"
    try:
        atomic_write(path, lambda tmp: meshio.write(tmp, mesh, file_format=_vtk_format(suffix)))
    except OSError as exc:
        raise FieldFileError(f"{path}: cannot write VTK file ({exc.strerror or exc})") from None
    return path


def _vtk_format(suffix: str) -> str:
    formats = {".vtu": "vtu", ".vtk": "vtk"}
    if suffix not in formats:
        raise FieldFileError(f"VTK export writes .vtu or .vtk files, got {suffix!r}")
    return formats[suffix]
