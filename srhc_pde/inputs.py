"""Every kind of input file the package reads, recognised and described (``srhc-pde check``).

:func:`recognise` tells a file's kind from what it holds, never from its name alone: an ``.npz``
is a field file (a ``meta`` record) or a controller bundle (a ``manifest``); a YAML file is a ROS
map_server map (an arena); a TOML file is a domain (``[boundary]`` and ``[goal]``), an arena
(``[boundary]``, no goal), a mission (``[[legs]]``) or a robot profile (``[[commands]]``); a
built-in name is the built-in of that name. A file that fits no kind, or two, is refused with what
each likely kind would need. :func:`describe` loads the file with its kind's reader (so every
check the package makes applies) and returns lines saying what it holds.

Bundles, fields and profiles are read with numpy alone (the robot's install); domains, arenas
and missions need the full install (meshio, shapely, scipy), and say so in one line without it.
"""

from __future__ import annotations

import math
import time
import zipfile
from pathlib import Path

from .core.errors import SrhcError, one_line

__all__ = ["KINDS", "FileKindError", "recognise", "describe"]

#: The kinds, with what a file of each holds.
KINDS = {
    "domain": "a TOML file with [boundary] (polygon or mesh) and [goal] (center, radius)",
    "arena": "a TOML file with [boundary] (polygon, mesh or map) and no [goal], or a map_server YAML map",
    "mission": "a TOML file with [[legs]] (domain, heading_deg) and a profile",
    "profile": "a TOML file with [[commands]] (name, omega range, gains, rate, speed)",
    "field": "an .npz field file from srhc-pde solve (a meta record)",
    "bundle": "an .npz controller bundle from srhc-pde export (a manifest record)",
}
#: The TOML keys that make each kind.
_SIGNATURE = {"domain": ("boundary", "goal"), "arena": ("boundary",), "mission": ("legs",), "profile": ("commands",)}


class FileKindError(SrhcError):
    """A file whose kind cannot be told, or that is not of the kind asked for."""


def _builtin(name: str) -> tuple[str, Path] | None:
    from .core.resources import BUILTIN, builtin_path

    for kind in ("domain", "mission", "profile"):
        if name in BUILTIN[kind][2]:
            return kind, builtin_path(kind, name)
    return None


def recognise(path, kind: str | None = None) -> tuple[str, Path]:
    """The kind of ``path`` (a file, or a built-in domain, mission or profile name) and the file.

    ``kind`` forces one of :data:`KINDS` (the file must then be of that form).

    Raises
    ------
    FileKindError
        Missing file, unknown ``kind``, or a file that fits no kind or two (naming what is missing
        for each likely kind).
    """
    if kind is not None and kind not in KINDS:
        raise FileKindError(f"unknown kind {kind!r}; valid kinds: {', '.join(KINDS)}")
    p = Path(path)
    if not p.is_file():
        found = _builtin(str(path)) if not p.suffix else None
        if found is None:
            from .core.resources import builtin_names

            names = "; ".join(f"built-in {k}s: {', '.join(builtin_names(k))}" for k in ("domain", "mission", "profile"))
            raise FileKindError(f"{p}: file not found ({names})")
        if kind is not None and kind != found[0]:
            raise FileKindError(f"{path!r} is the built-in {found[0]}, not {_a(kind)}")
        return found
    candidates = _npz_kinds(p) if p.suffix.lower() == ".npz" else (
        ["arena"] if p.suffix.lower() in (".yaml", ".yml") else _toml_kinds(p))
    if kind is not None:
        if kind not in candidates:
            raise FileKindError(f"{p}: not {_a(kind)}: {kind} files are {KINDS[kind]}" + _missing(p, [kind]))
        return kind, p
    if len(candidates) == 1:
        return candidates[0], p
    if not candidates:
        likely = ["field", "bundle"] if p.suffix.lower() == ".npz" else list(_SIGNATURE)
        raise FileKindError(f"{p}: fits no kind the package reads" + _missing(p, likely))
    raise FileKindError(f"{p}: fits {' and '.join(candidates)} alike; say which with --kind "
                        f"({'; '.join(f'{k}: {KINDS[k]}' for k in candidates)})")


def _npz_kinds(p: Path) -> list[str]:
    try:
        with zipfile.ZipFile(p) as zf:
            names = set(zf.namelist())
    except (zipfile.BadZipFile, OSError):
        return []
    return [k for k, member in (("field", "meta.npy"), ("bundle", "manifest.npy")) if member in names]


def _toml(p: Path) -> dict | None:
    import tomllib

    try:
        return tomllib.loads(p.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError, OSError):
        return None


def _toml_kinds(p: Path) -> list[str]:
    data = _toml(p)
    if data is None:
        return []
    found = [k for k, keys in _SIGNATURE.items() if all(key in data for key in keys)]
    if "domain" in found:
        found.remove("arena")  # a goal makes it a domain
    return found


def _a(kind: str) -> str:
    return f"{'an' if kind[0] in 'aeiou' else 'a'} {kind}"


def _missing(p: Path, kinds: list[str]) -> str:
    """``: a domain needs …; …`` for the likely ``kinds`` of ``p``."""
    if p.suffix.lower() == ".npz":
        return " (" + "; ".join(f"{_a(k)} is {KINDS[k]}" for k in kinds) + ")"
    data = _toml(p)
    if data is None:
        return f" (not readable as TOML; {'; '.join(f'{_a(k)} is {KINDS[k]}' for k in kinds)})"
    parts = []
    for k in kinds:
        lacks = [key for key in _SIGNATURE.get(k, ()) if key not in data]
        if k == "arena" and "goal" in data:
            lacks.append("no [goal] (a goal makes it a domain)")
        parts.append(f"{_a(k)} needs {', '.join(lacks)}" if lacks else f"{_a(k)}: {KINDS[k]}")
    return f" (keys found: {', '.join(sorted(data)) or 'none'}; " + "; ".join(parts) + ")"


def describe(path, kind: str | None = None, h: float | None = None, n_theta: int | None = None) -> list[str]:
    """Recognise ``path`` (:func:`recognise`), load it with its kind's reader and return lines
    saying what it holds (a domain with its grid at ``h`` mm and ``n_theta`` headings, default the
    default resolution). Raises the reader's error for a file it refuses."""
    kind, p = recognise(path, kind)
    try:
        return _domain(p, h, n_theta) if kind == "domain" else _DESCRIBE[kind](p)
    except ImportError as exc:
        what = f"{exc.name} is missing" if exc.name else one_line(exc)
        raise FileKindError(f"{p}: checking a {kind} needs the full install ({what}): pip install srhc-pde") from None


def _domain(p: Path, h: float | None, n_theta: int | None) -> list[str]:
    from .core.grid import GOAL, INTERIOR, classify_nodes
    from .formats.domainfile import load_domain
    from .numerics.fieldsolve import make_grid

    domain = load_domain(p)
    grid = make_grid(domain, h, n_theta)
    labels = classify_nodes(grid, domain)
    r = domain.region
    return [f"{domain.source}: domain {domain.name!r} is valid",
            f"  outer boundary   {len(r.outer)} vertices, {len(r.holes)} hole(s), area {r.area:g} mm^2",
            f"  goal             center {domain.goal.center}, radius {domain.goal.radius:g} mm",
            f"  grid             h = {grid.h:g} mm, n_theta = {grid.n_theta}, {grid.nx} x {grid.ny} nodes",
            f"  unknowns         {int((labels == INTERIOR).sum()) * grid.n_theta:,} "
            f"({int((labels == GOAL).sum())} goal nodes per heading)"]


def _arena(p: Path) -> list[str]:
    from .planning.arena import load_arena

    if p.suffix.lower() in (".yaml", ".yml"):  # a bare map: read it as an arena of that map
        from .planning.arena import Arena, read_map_server

        free, occupied = read_map_server(p)
        arena = Arena(p.stem, free, str(p), occupied)
    else:
        arena = load_arena(p)
    x0, y0, x1, y1 = arena.bounds
    parts = list(getattr(arena.free, "geoms", [arena.free]))
    holes = sum(len(g.interiors) for g in parts)
    return [f"{p}: arena {arena.name!r} is valid",
            f"  extent           x {x0:g} .. {x1:g} mm, y {y0:g} .. {y1:g} mm",
            f"  free space       {arena.free.area:,.0f} mm^2 in {len(parts)} part(s), {holes} obstacle(s) inside"]


def _mission(p: Path) -> list[str]:
    from .missions.mission import load_mission

    m = load_mission(p)
    h, n_theta = m.resolution
    lines = [f"{p}: mission {m.name!r} is valid",
             f"  start            x = {m.start[0]:g} mm, y = {m.start[1]:g} mm, theta = {math.degrees(m.start[2]):g} deg",
             f"  model            v = {m.model.v:g} mm/s, sigma = {m.model.sigma:g}; feedback {m.feedback_hz:g} Hz; "
             f"mode {m.mode}",
             f"  profile          {m.profile.name!r} ({len(m.profile.commands)} commands)",
             f"  resolution       {'default' if h is None else f'h = {h:g} mm'}"
             f"{'' if n_theta is None else f', n_theta = {n_theta}'}",
             f"  legs             {len(m.legs)}"]
    for k, (leg, wp) in enumerate(zip(m.legs, m.waypoints[1:])):
        lines.append(f"    leg {k:<3} domain {leg.domain.name!r}, goal at ({wp[0]:g}, {wp[1]:g}) mm")
    return lines


def _profile(p: Path) -> list[str]:
    from .core.commands import load_profile

    prof = load_profile(p)
    lines = [f"{p}: robot profile {prof.name!r} is valid"]
    if prof.model is not None:
        lines.append(f"  model            v = {prof.model[0]:g} mm/s, sigma = {prof.model[1]:g} rad/sqrt(s)")
    for c in prof.commands:
        lines.append(f"  {c.name:<24} omega* in {'[' if c.min_inclusive else '('}{c.omega_min:g}, {c.omega_max:g}"
                     f"{']' if c.max_inclusive else ')'} rad/s -> gains {c.gains}, rate {c.rate:g} rad/s, "
                     f"speed {c.speed:g} mm/s")
    if prof.notes:
        lines.append(f"  notes            {prof.notes}")
    return lines


def _field(p: Path) -> list[str]:
    from .core.field import Field

    f = Field.load(p)
    gr = f.grid
    return [f"{p}: {f.kind.value} field of domain {f.domain.name!r} is valid (checksum verified)",
            f"  method           {f.method}, scheme {f.meta.get('scheme')}, model {f.meta.get('model')}",
            f"  grid             h = {gr.h:g} mm, n_theta = {gr.n_theta}, {gr.nx} x {gr.ny} x {gr.n_theta}"
            + ("" if f.patch is None else f"; goal patch h = {f.goal_patch.h:g} mm")]


def _bundle(p: Path) -> list[str]:
    from .core.bundle import load_bundle

    t0 = time.perf_counter()
    b = load_bundle(p)
    checked = b.verify()
    m = b.manifest
    n_records = sum(len(fe["digests"]) for fe in m["fields"])
    return [f"{p}: bundle of mission {m.get('mission')!r} is valid",
            f"  legs             {len(m['legs'])} on {len(m['fields'])} fields, profile {m['profile'].get('name')!r}",
            f"  checksums        the manifest and all {n_records} records verified (SHA-256 of {checked / 1e6:.2f} MB, "
            f"{time.perf_counter() - t0:.2f} s)"]


_DESCRIBE = {"arena": _arena, "mission": _mission, "profile": _profile, "field": _field,
             "bundle": _bundle}
