import re

import meshio
import numpy as np
import pytest
from scipy.spatial import Delaunay

import srhc_pde
from srhc_pde import DomainError, GridError, load_domain
from srhc_pde.numerics.fieldsolve import make_grid

CANONICAL = {
    "straight": ([(-30, -50), (230, -50), (230, 50), (-30, 50)], (200, 0)),
    "left": ([(-30, -50), (150, -50), (150, 180), (50, 180), (50, 50), (-30, 50)], (100, 130)),
    "right": ([(-30, 50), (150, 50), (150, -180), (50, -180), (50, -50), (-30, -50)], (100, -130)),
}


@pytest.mark.parametrize("name", sorted(CANONICAL))
def test_canonical_geometry_exact(domains, name):
    verts, center = CANONICAL[name]
    d = domains[name]
    got = {tuple(v) for v in d.region.outer.tolist()}
    assert got == {tuple(map(float, v)) for v in verts}
    assert len(d.region.outer) == len(verts) and not d.region.holes
    assert d.goal.center == center and d.goal.radius == 20.0


def test_right_is_mirror_of_left(domains):
    m = domains["left"].mirrored_y()
    assert m.digest() == domains["right"].digest()


def write_domain(tmp_path, body, name="d.toml"):
    p = tmp_path / name
    p.write_text(body)
    return p


def test_inline_polygon_with_hole(tmp_path):
    p = write_domain(tmp_path, """
name = "box"
[boundary]
polygon = [[0, 0], [100, 0], [100, 60], [0, 60]]
holes = [[[40, 20], [60, 20], [60, 40], [40, 40]]]
[goal]
center = [85, 30]
radius = 8
""")
    d = srhc_pde.load_domain(p)
    assert d.region.area == pytest.approx(6000 - 400)
    assert not d.contains(np.array([[50.0, 30.0]]))[0]


def _holed_mesh(tmp_path, fmt, suffix):
    outer = [(0, 0), (100, 0), (100, 60), (0, 60)]
    hole = [(40, 20), (60, 20), (60, 40), (40, 40)]
    pts = np.array(outer + hole, float)
    tri = Delaunay(pts).simplices
    cen = pts[tri].mean(axis=1)
    keep = ~((cen[:, 0] > 40) & (cen[:, 0] < 60) & (cen[:, 1] > 20) & (cen[:, 1] < 40))
    mesh = meshio.Mesh(np.column_stack([pts, np.zeros(len(pts))]), [("triangle", tri[keep])])
    path = tmp_path / f"holed{suffix}"
    meshio.write(path, mesh, file_format=fmt)
    return path


@pytest.mark.parametrize("fmt,suffix", [("vtu", ".vtu"), ("obj", ".obj")])
def test_mesh_with_hole(tmp_path, fmt, suffix):
    mesh = _holed_mesh(tmp_path, fmt, suffix)
    p = write_domain(tmp_path, f'[boundary]\nmesh = "{mesh.name}"\n[goal]\ncenter = [85, 30]\nradius = 8\n')
    d = srhc_pde.load_domain(p)
    assert d.name == "d"
    assert len(d.region.outer) == 4 and len(d.region.holes) == 1
    assert d.region.area == pytest.approx(6000 - 400)


def test_mesh_of_line_cells(tmp_path):
    pts = np.array([(0, 0), (100, 0), (100, 60), (0, 60)], float)
    lines = np.array([[0, 1], [1, 2], [2, 3], [3, 0]])
    meshio.write(tmp_path / "lines.vtu", meshio.Mesh(np.column_stack([pts, np.zeros(4)]), [("line", lines)]))
    p = write_domain(tmp_path, '[boundary]\nmesh = "lines.vtu"\n[goal]\ncenter = [85, 30]\nradius = 8\n')
    assert srhc_pde.load_domain(p).region.area == pytest.approx(6000)


GOAL = "[goal]\ncenter = [50, 30]\nradius = 8\n"


@pytest.mark.parametrize(
    "body,needle",
    [
        ('[boundary]\nmesh = "missing.msh"\n' + GOAL, "mesh file not found"),
        ('[boundary]\nmesh = "junk.msh"\n' + GOAL, "meshio cannot read"),
        ('[boundary]\nmesh = "points.vtu"\n' + GOAL, "no 2D cells"),
        ("[boundary]\npolygon = [[0, 0], [100, 60], [100, 0], [0, 60]]\n" + GOAL, "intersects itself"),
        ("[boundary]\npolygon = [[0, 0], [50, 0], [100, 0]]\n" + GOAL, "zero area"),
        ("[boundary]\npolygon = [[0, 0], [100, 0], [100, 60], [0, 60]]\n[goal]\ncenter = [150, 30]\nradius = 8\n",
         "not inside the domain"),
        ("[boundary]\npolygon = [[0, 0], [100, 0], [100, 60], [0, 60]]\n[goal]\ncenter = [95, 30]\nradius = 8\n",
         "is not inside the domain"),
        ("[boundary]\npolygon = [[0, 0], [100, 0], [100, 60], [0, 60]]\n", "missing [goal]"),
        (GOAL, "missing [boundary]"),
        ("this is = = not toml", "not a valid TOML"),
        ("[boundary]\npolygon = [[0, 0], [100, 0], [100, 60], [0, 60]]\n[goal]\ncenter = [50, 30]\nradius = -1\n",
         "radius must be finite and > 0"),
    ],
)
def test_bad_domains(tmp_path, body, needle):
    (tmp_path / "junk.msh").write_text("this is not a mesh\n")
    meshio.write(tmp_path / "points.vtu", meshio.Mesh(np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]), [("vertex", np.arange(3)[:, None])]))
    p = write_domain(tmp_path, body)
    with pytest.raises(DomainError) as exc:
        srhc_pde.load_domain(p)
    assert needle in str(exc.value)
    assert str(p) in str(exc.value) or "missing.msh" in str(exc.value) or "junk.msh" in str(exc.value) or "points.vtu" in str(exc.value)


def test_mesh_without_a_boundary(tmp_path):
    """Every edge shared by two cells (a triangle given twice): refused, not a numpy error (found by fuzzing)."""
    from srhc_pde.formats.domainfile import read_boundary_mesh

    pts = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0]])
    meshio.write(tmp_path / "dup.msh", meshio.Mesh(pts, [("triangle", np.array([[0, 1, 2], [0, 1, 2]]))]),
                 file_format="gmsh22")
    with pytest.raises(DomainError, match="no boundary"):
        read_boundary_mesh(tmp_path / "dup.msh")


def test_missing_domain_file(tmp_path):
    with pytest.raises(DomainError, match="domain file not found"):
        srhc_pde.load_domain(tmp_path / "nope.toml")


def test_goal_radius_under_two_cells(domains):
    with pytest.raises(GridError, match="under two grid cells"):
        make_grid(domains["straight"], h=11.0, n_theta=16)
    make_grid(domains["straight"], h=10.0, n_theta=16)


@pytest.mark.parametrize("text,needle", [
    ('name = "d"\n[boundary]\npolygon = [[0, 0], [100, 0], [100, 100], [0, 100]]\n[goal]\ncenter = [50, 50]\nraduis = 20\n',
     "[goal]: unknown key 'raduis'; valid keys: radius, center"),
    ('name = "d"\ncolour = "red"\n[boundary]\npolygon = [[0, 0], [100, 0], [100, 100], [0, 100]]\n[goal]\n'
     'center = [50, 50]\nradius = 20\n', "unknown key 'colour'"),
    ('name = "d"\n[resolution]\nh = 2\n[boundary]\npolygon = [[0, 0], [100, 0], [100, 100], [0, 100]]\n[goal]\n'
     'center = [50, 50]\nradius = 20\n', "unknown key 'resolution'; valid keys:"),
    ('name = "d"\n[boundary]\npolygn = [[0, 0], [100, 0], [100, 100], [0, 100]]\n[goal]\ncenter = [50, 50]\n'
     'radius = 20\n', "[boundary]: unknown key 'polygn'; valid keys: polygon"),
])
def test_unknown_keys_are_errors_that_name_them(tmp_path, text, needle):
    path = tmp_path / "d.toml"
    path.write_text(text)
    with pytest.raises(DomainError, match=re.escape(needle)) as exc:
        load_domain(path)
    assert "d.toml" in str(exc.value)
