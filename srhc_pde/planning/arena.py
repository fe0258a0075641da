"""Arenas: where the robot may go, from walls and obstacles, a mesh, or a ROS map_server map.

An arena file is TOML in mm, with the domain file's boundary forms and no goal::

    name = "lab"
    [boundary]
    polygon = [[0, 0], [1000, 0], [1000, 600], [0, 600]]       # walls
    holes = [[[200, 100], [260, 100], [260, 560], [200, 560]]]  # obstacles (may touch the walls)
    # or: mesh = "arena.msh"   (anything meshio reads, as for domains)
    # or: map = "map.yaml"     (a ROS map_server map)

A map_server map is YAML with ``image``, ``resolution`` (m/pixel), ``origin`` [x, y, yaw] (m, of
the lower-left pixel), ``negate``, ``occupied_thresh``, ``free_thresh`` and ``mode``, and a PGM or
PNG image whose row 0 is the top. A pixel's occupancy is p = (255 − value)/255 (value/255 with
``negate``); it is free when p < ``free_thresh`` (unknown counts as occupied). The free space is
the union of the free pixels' squares, simplified by a few mm *inwards* only: it never covers an
occupied pixel. A nonzero yaw is refused (map_server ignores it too).

The free space is a shapely geometry (polygons with holes, in mm); ``shrunk(mm)`` gives it less
a margin (the robot's half-width, or a clearance).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core.errors import SrhcError, check_keys, read_number, read_toml
from ..core.geometry import Region

__all__ = ["ArenaError", "Arena", "load_arena", "read_map_server", "polygon_parts", "polygon_region", "eroded", "MAP_SIMPLIFY_MM",
           "half_width"]

#: How far (mm) the map's pixel staircase may be straightened, always towards the free side.
MAP_SIMPLIFY_MM = 2.0


class ArenaError(SrhcError):
    """An arena file, map or geometry that cannot be used."""


@dataclass(frozen=True)
class Arena:
    """The free space of an arena.

    Attributes
    ----------
    name : str
    free : shapely Polygon or MultiPolygon
        Where the robot's reference point may be, mm.
    source : str
    occupied : callable, optional
        For maps: ``occupied(points (n, 2)) -> bool (n,)``, the map's own verdict per point
        (tests check that no domain reaches an occupied pixel).
    """

    name: str
    free: object
    source: str = ""
    occupied: object = field(default=None, compare=False, repr=False)
    #: the free space before :meth:`inflated` shrank it by ``inflation_mm`` (None: not inflated)
    uninflated: object = field(default=None, compare=False, repr=False)
    inflation_mm: float = 0.0
    #: the outer walls' polygon (polygon and mesh arenas): what is inside it and not free is an obstacle
    walls: object = field(default=None, compare=False, repr=False)

    def __post_init__(self):
        if self.free.is_empty or self.free.area <= 0:
            raise ArenaError(f"{self.where}: the arena has no free space")

    @property
    def where(self) -> str:
        return f"arena {self.name!r}" + (f" ({self.source})" if self.source else "")

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        return tuple(float(v) for v in self.free.bounds)

    def inflated(self, mm: float) -> "Arena":
        """The arena with the free space shrunk by ``mm`` (the robot's half-width)."""
        if not (math.isfinite(mm) and mm >= 0):
            raise ArenaError(f"{self.where}: --inflate must be a finite number of mm >= 0, got {mm!r}")
        if mm == 0:
            return self
        free = eroded(self.free, mm)
        if free.is_empty:
            raise ArenaError(f"{self.where}: inflating by {mm:g} mm leaves no free space")
        return Arena(self.name, free, self.source, self.occupied, self.uninflated or self.free, self.inflation_mm + mm,
                     self.walls)

    def shrunk(self, mm: float):
        """The free space less a margin of ``mm`` (a shapely geometry, possibly empty): every
        point of it is at least ``mm`` from the walls (:func:`eroded`)."""
        return eroded(self.free, mm) if mm > 0 else self.free

    def distance_to_walls(self, p) -> float:
        """Distance (mm) from point ``p`` to the nearest wall or obstacle (0 outside the free space)."""
        import shapely

        pt = shapely.Point(float(p[0]), float(p[1]))
        return float(self.free.boundary.distance(pt)) if self.free.covers(pt) else 0.0

    def contains(self, points) -> np.ndarray:
        """Mask of ``(n, 2)`` points in the free space."""
        import shapely

        pts = np.asarray(points, float).reshape(-1, 2)
        return shapely.contains_xy(self.free, pts[:, 0], pts[:, 1])


def half_width(profile, inflate: float | None = None) -> float:
    """How far (mm) the planner keeps the tracked point off walls: ``inflate`` when given, else the
    profile's ``half_width_mm`` (0 when the profile does not give one)."""
    if inflate is not None:
        return float(inflate)
    return float(profile.half_width_mm or 0.0)


def eroded(geom, mm: float, quad_segs: int = 4):
    """``geom`` shrunk so that every point left is at least ``mm`` from its boundary.

    shapely approximates the offset's round corners by chords, which cut inside the arcs by up to
    r (1 − cos(45°/quad_segs)); offsetting by r = mm / cos(45°/quad_segs) keeps even the chords
    ``mm`` away.
    """
    return geom.buffer(-mm / math.cos(math.pi / (4 * quad_segs)), quad_segs=quad_segs)


def polygon_parts(geom) -> list:
    """The polygons of a shapely Polygon or MultiPolygon."""
    return list(geom.geoms) if hasattr(geom, "geoms") else [geom]


def polygon_region(poly) -> Region:
    """A shapely Polygon as a :class:`~srhc_pde.core.geometry.Region` (its rings without the closing vertex)."""
    return Region(np.asarray(poly.exterior.coords)[:-1], tuple(np.asarray(r.coords)[:-1] for r in poly.interiors))


def _free_space(region: Region, path):
    """The walls' polygon less the obstacles (which may touch the walls or each other)."""
    import shapely
    import shapely.validation

    outer = shapely.Polygon(region.outer)
    if not outer.is_valid:
        raise ArenaError(f"{path}: the walls are not a simple polygon ({shapely.validation.explain_validity(outer)})")
    holes = []
    for k, h in enumerate(region.holes):
        hole = shapely.Polygon(h)
        if not hole.is_valid:
            raise ArenaError(f"{path}: obstacle {k} is not a simple polygon ({shapely.validation.explain_validity(hole)})")
        holes.append(hole)
    return outer.difference(shapely.unary_union(holes)) if holes else outer


def load_arena(path) -> Arena:
    """Read an arena file (see the module docstring).

    Raises
    ------
    ArenaError, DomainError
        With the file named: missing or invalid file, unknown or missing keys, bad geometry,
        an unreadable map (naming the key), a map without free pixels.
    """
    from ..formats.domainfile import read_boundary

    path = Path(path)
    data = read_toml(path, "arena file", ArenaError)
    check_keys(data, ("name", "boundary"), str(path), ArenaError)
    name = str(data.get("name", path.stem))
    b = data.get("boundary")
    if not isinstance(b, dict):
        raise ArenaError(f"{path}: missing [boundary] table (with 'polygon', 'mesh' or 'map')")
    check_keys(b, ("polygon", "holes", "mesh", "map"), f"{path} [boundary]", ArenaError)
    forms = [k for k in ("polygon", "mesh", "map") if k in b]
    if len(forms) != 1:
        raise ArenaError(f"{path}: [boundary] needs exactly one of 'polygon', 'mesh' or 'map', got "
                         f"{', '.join(forms) or 'none'}")
    if forms == ["map"]:
        free, occupied = read_map_server(path.parent / str(b["map"]))
        return Arena(name, free, str(path), occupied)
    import shapely

    region = read_boundary(b, path)
    return Arena(name, _free_space(region, path), str(path), walls=shapely.Polygon(region.outer))


def read_map_server(yaml_path):
    """Free space (mm) and an occupied-pixel test of a ROS map_server map (see the module docstring)."""
    import shapely
    import yaml

    yaml_path = Path(yaml_path)
    if not yaml_path.is_file():
        raise ArenaError(f"{yaml_path}: map YAML not found")
    try:
        meta = yaml.safe_load(yaml_path.read_text())
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
        detail = " ".join(str(getattr(exc, "problem", None) or exc).split())
        raise ArenaError(f"{yaml_path}: not a valid YAML file ({where}{detail})") from None
    if not isinstance(meta, dict):
        raise ArenaError(f"{yaml_path}: a map_server YAML is a mapping with image, resolution, origin, ...")

    def number(key, default=None):
        return read_number(meta, key, str(yaml_path), ArenaError, default)

    res_mm = 1000.0 * number("resolution")
    if res_mm <= 0:
        raise ArenaError(f"{yaml_path}: 'resolution' must be > 0 m/pixel, got {res_mm / 1000:g}")
    origin = meta.get("origin")
    if not (isinstance(origin, list) and len(origin) == 3):
        raise ArenaError(f"{yaml_path}: 'origin' must be [x, y, yaw] (m, m, rad), got {origin!r}")
    try:
        ox, oy, yaw = (float(v) for v in origin)
    except (TypeError, ValueError):
        raise ArenaError(f"{yaml_path}: 'origin' must be [x, y, yaw] numbers, got {origin!r}") from None
    if abs(yaw) > 1e-9:
        raise ArenaError(f"{yaml_path}: 'origin' yaw {yaw:g} rad is not supported (map_server ignores it too); use 0")
    free_t, occ_t = number("free_thresh", 0.196), number("occupied_thresh", 0.65)
    if not 0 <= free_t <= occ_t <= 1:
        raise ArenaError(f"{yaml_path}: thresholds need 0 <= free_thresh ({free_t:g}) <= occupied_thresh ({occ_t:g}) <= 1")
    negate = meta.get("negate", 0)
    if negate not in (0, 1, True, False):
        raise ArenaError(f"{yaml_path}: 'negate' must be 0 or 1, got {negate!r}")
    mode = meta.get("mode", "trinary")
    if mode not in ("trinary", "scale", "raw"):
        raise ArenaError(f"{yaml_path}: 'mode' must be trinary, scale or raw, got {mode!r}")
    if "image" not in meta:
        raise ArenaError(f"{yaml_path}: missing key 'image'")
    img_path = yaml_path.parent / str(meta["image"])
    try:
        from PIL import Image

        with Image.open(img_path) as im:
            im.load()
            if im.mode in ("RGBA", "LA", "P"):
                im = im.convert("LA")
                arr = np.asarray(im, dtype=np.float64)[..., 0]
            else:
                arr = np.asarray(im.convert("L"), dtype=np.float64)
    except FileNotFoundError:
        raise ArenaError(f"{yaml_path}: image {img_path} (key 'image') not found") from None
    except (OSError, ValueError) as exc:
        raise ArenaError(f"{yaml_path}: cannot read image {img_path} (key 'image'): {exc}") from None
    if mode == "raw":
        occ = arr / 100.0  # raw: values are occupancy percentages
    else:
        occ = arr / 255.0 if negate else (255.0 - arr) / 255.0
    free_px = occ < free_t  # unknown (between the thresholds) and occupied both count as not free
    if not free_px.any():
        raise ArenaError(f"{yaml_path}: the map has no free pixels (free_thresh {free_t:g})")
    h_px = free_px.shape[0]
    x0, y0 = 1000.0 * ox, 1000.0 * oy
    corners = np.array([x0, y0, x0 + free_px.shape[1] * res_mm, y0 + h_px * res_mm])
    if not (np.all(np.isfinite(corners)) and np.abs(corners).max() * 1e-9 < res_mm):
        raise ArenaError(f"{yaml_path}: 'origin' {origin!r} with 'resolution' {res_mm / 1000:g} m/pixel puts the "
                         f"map's corners at {corners[0]:g}, {corners[1]:g} … {corners[2]:g}, {corners[3]:g} mm, "
                         "beyond what a pixel's size resolves; use an origin within 10^9 pixels of (0, 0)")
    # the union of the free pixels' squares, built from horizontal runs; image row 0 is the top
    boxes = []
    for r in range(h_px):
        row = free_px[r]
        if not row.any():
            continue
        d = np.diff(np.concatenate([[0], row.astype(np.int8), [0]]))
        starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
        y_lo = y0 + (h_px - 1 - r) * res_mm
        boxes += [shapely.box(x0 + a * res_mm, y_lo, x0 + b * res_mm, y_lo + res_mm) for a, b in zip(starts, ends)]
    exact = shapely.unary_union(boxes)
    tol = min(MAP_SIMPLIFY_MM, 0.45 * res_mm)
    simple = exact.buffer(-tol, join_style="mitre").simplify(tol).intersection(exact)
    free = simple if not simple.is_empty else exact
    free = shapely.unary_union([p for p in polygon_parts(free) if p.area > 4 * res_mm**2]) or exact

    def occupied(points) -> np.ndarray:
        pts = np.asarray(points, float).reshape(-1, 2)
        col = np.floor((pts[:, 0] - x0) / res_mm).astype(np.int64)
        row = h_px - 1 - np.floor((pts[:, 1] - y0) / res_mm).astype(np.int64)
        inside = (col >= 0) & (col < free_px.shape[1]) & (row >= 0) & (row < h_px)
        out = np.ones(len(pts), dtype=bool)
        out[inside] = ~free_px[row[inside], col[inside]]
        return out

    return free, occupied
