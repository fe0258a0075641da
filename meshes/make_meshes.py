"""Write the canonical domains' boundary meshes (DESIGN §8) as gmsh files.

Run from anywhere: ``python meshes/make_meshes.py``. Each polygon is triangulated by ear
clipping (the polygons are simple and have no holes) and written as an ASCII gmsh 2.2
``.msh`` file beside this script; the domain TOML files point at them.
"""

from pathlib import Path

import meshio
import numpy as np

HERE = Path(__file__).resolve().parent

POLYGONS = {
    "straight": [(-30, -50), (230, -50), (230, 50), (-30, 50)],
    "left": [(-30, -50), (150, -50), (150, 180), (50, 180), (50, 50), (-30, 50)],
    "right": [(-30, 50), (150, 50), (150, -180), (50, -180), (50, -50), (-30, -50)],
}


def ear_clip(poly: np.ndarray) -> np.ndarray:
    """Triangles (index triples, counter-clockwise) of a simple polygon."""
    area = 0.5 * np.sum(poly[:, 0] * np.roll(poly[:, 1], -1) - np.roll(poly[:, 0], -1) * poly[:, 1])
    idx = list(range(len(poly))) if area > 0 else list(range(len(poly)))[::-1]

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    tris = []
    while len(idx) > 3:
        for n in range(len(idx)):
            a, b, c = idx[n - 1], idx[n], idx[(n + 1) % len(idx)]
            pa, pb, pc = poly[a], poly[b], poly[c]
            if cross(pa, pb, pc) <= 0:
                continue  # reflex corner
            others = [poly[m] for m in idx if m not in (a, b, c)]
            if any(cross(pa, pb, p) >= 0 and cross(pb, pc, p) >= 0 and cross(pc, pa, p) >= 0 for p in others):
                continue
            tris.append((a, b, c))
            idx.pop(n)
            break
        else:
            raise ValueError("polygon is not simple")
    tris.append(tuple(idx))
    return np.array(tris)


def main():
    for name, verts in POLYGONS.items():
        pts = np.array(verts, dtype=float)
        tris = ear_clip(pts)
        mesh = meshio.Mesh(
            np.column_stack([pts, np.zeros(len(pts))]),
            [("triangle", tris)],
            cell_data={"gmsh:physical": [np.ones(len(tris), dtype=int)],
                       "gmsh:geometrical": [np.ones(len(tris), dtype=int)]},
        )
        out = HERE / f"{name}.msh"
        meshio.write(out, mesh, file_format="gmsh22", binary=False)
        print(f"wrote {out} ({len(tris)} triangles)")


if __name__ == "__main__":
    main()
