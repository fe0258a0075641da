"""The planner's test arenas (the benchmark's and the tests'): the slalom room as polygons and as a
ROS map_server map, and the wall course rebuilt as an arena.

- ``slalom``: a 1000 x 600 mm room with three staggered 40 mm obstacles hanging from alternate
  walls, leaving 100 mm gaps: a path from (60, 300) to (940, 300) must slalom.
- ``slalom_map``: the same room drawn at 5 mm/pixel (walls one pixel thick, a 50 x 50 mm patch
  of unknown), origin (-0.1, 0.2) m.
- ``wall_course``: the union of the hand-made wall course's five placed leg domains.
- ``clutter``: the re-planning benchmark's room: an L of 1.6 m x 1.2 m (the horizontal arm 600 mm
  deep) with two boxes and a round obstacle; from the top of the vertical arm to the end of the
  horizontal one. ``CLUTTER_BLOCKS`` are the obstacles that appear across its planned route.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

SLALOM = """name = "slalom"
[boundary]
polygon = [[0, 0], [1000, 0], [1000, 600], [0, 600]]
holes = [[[250, 0], [290, 0], [290, 500], [250, 500]], [[480, 100], [520, 100], [520, 600], [480, 600]],
         [[710, 0], [750, 0], [750, 500], [710, 500]]]
"""
SLALOM_OBSTACLES = ((250, 0, 290, 500), (480, 100, 520, 600), (710, 0, 750, 500))
CLUTTER = """name = "clutter"
[boundary]
polygon = [[0, 0], [1600, 0], [1600, 600], [800, 600], [800, 1200], [0, 1200]]
holes = [[[200, 500], [450, 500], [450, 700], [200, 700]], [[1000, 160], [1200, 160], [1200, 380], [1000, 380]],
         [[690, 250], [674, 310], [630, 354], [570, 370], [510, 354], [466, 310], [450, 250], [466, 190],
          [510, 146], [570, 130], [630, 146], [674, 190]]]
"""
#: start pose (mm, mm, rad) and goal (mm) of the benchmark runs, per arena
REQUESTS = {"clutter": ((150.0, 1050.0, -1.5707963267948966), (1450.0, 300.0)),
            "slalom": ((60.0, 300.0, 0.0), (940.0, 300.0)),
            "slalom_map": ((-40.0, 500.0, 0.0), (840.0, 500.0)),
            "wall_course": ((0.0, 0.0, 0.0), (830.0, 230.0))}


def write_clutter(folder) -> Path:
    path = Path(folder) / "clutter.toml"
    path.write_text(CLUTTER)
    return path


def write_slalom(folder) -> Path:
    path = Path(folder) / "slalom.toml"
    path.write_text(SLALOM)
    return path


def write_room_map(folder, *, name="room", negate=0, res=0.005, origin=(-0.1, 0.2, 0.0), free_thresh=0.196) -> Path:
    """The slalom room as a map_server map (YAML, PGM) and an arena TOML naming it; returns the TOML."""
    from PIL import Image

    folder = Path(folder)
    per_mm = 1.0 / (res * 1000.0)  # pixels per mm
    w, h = int(round(1000 * per_mm)), int(round(600 * per_mm))
    img = np.full((h, w), 254, dtype=np.uint8)  # free: occupancy 1/255

    def box(x0, y0, x1, y1, value):  # room mm; image row 0 is the top
        c0, c1 = int(round(x0 * per_mm)), int(round(x1 * per_mm))
        r0, r1 = h - int(round(y1 * per_mm)), h - int(round(y0 * per_mm))
        img[max(r0, 0):r1, max(c0, 0):c1] = value

    for ob in SLALOM_OBSTACLES:
        box(*ob, 0)
    box(100, 400, 150, 450, 205)  # unknown: occupancy 50/255, above the default free threshold
    img[0, :] = img[-1, :] = img[:, 0] = img[:, -1] = 0
    if negate:
        img = 255 - img
    Image.fromarray(img).save(folder / f"{name}.pgm")
    (folder / f"{name}.yaml").write_text(
        f"image: {name}.pgm\nresolution: {res}\norigin: [{origin[0]}, {origin[1]}, {origin[2]}]\n"
        f"negate: {negate}\noccupied_thresh: 0.65\nfree_thresh: {free_thresh}\nmode: trinary\n")
    toml = folder / f"{name}.toml"
    toml.write_text(f'name = "{name}"\n[boundary]\nmap = "{name}.yaml"\n')
    return toml


def wall_course_arena():
    """The hand-made wall course's free space: its five placed leg domains, united."""
    import shapely

    from srhc_pde.planning.arena import Arena
    from srhc_pde.missions.mission import load_mission

    m = load_mission("wall_course")
    parts = []
    for leg in m.legs:
        r = leg.domain.region
        parts.append(shapely.Polygon(leg.pose.points_to_world(r.outer), [leg.pose.points_to_world(h) for h in r.holes]))
    return Arena("wall_course", shapely.unary_union(parts).buffer(0), "meshes/wall_course.toml (legs united)")
