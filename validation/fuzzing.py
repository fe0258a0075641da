"""The fuzzed readers, shared by ``tests/test_fuzz.py`` and ``validation/robustness.py``.

Each entry of :func:`readers` is an input strategy (hypothesis) and a function that writes one
drawn input into a folder and reads it with the package's reader. The property of every reader:
a valid object, or a clean refusal (an ``SrhcError``, a ``ValueError`` for pose datagrams) with a
one-line message — never another exception.
"""

from __future__ import annotations

import io
import zipfile
from pathlib import Path

import numpy as np
from hypothesis import strategies as st

from srhc_pde import Field, SrhcError
from srhc_pde.missions.mission import relocated_mission_text

MESHES = Path(__file__).resolve().parents[1] / "meshes"
READERS = ("domain TOML", "arena TOML", "profile TOML", "mission TOML", "boundary mesh (.msh)", "map_server YAML",
           "map_server image", "field .npz", "bundle .npz", "identification log", "Motive CSV", "Vicon CSV",
           "runtime log", "ROS 1 bag", "MCAP bag", "pose datagram")

DOMAIN = '''name = "d"
[boundary]
polygon = [[0, 0], [120, 0], [120, 80], [0, 80]]
holes = [[[40, 20], [60, 20], [60, 40], [40, 40]]]
[goal]
center = [100, 60]
radius = 10
'''
ARENA = '''name = "a"
[boundary]
polygon = [[0, 0], [400, 0], [400, 300], [0, 300]]
holes = [[[100, 0], [140, 0], [140, 200], [100, 200]]]
'''
MAP_YAML = """image: m.pgm
resolution: 0.005
origin: [-0.1, 0.2, 0.0]
negate: 0
occupied_thresh: 0.65
free_thresh: 0.196
mode: trinary
"""
TOKENS = ["[", "]", "=", ",", '"', "\n", "0", "-1", "1e309", "nan", "inf", "[[", "]]", "name", "polygon", "holes",
          "center", "radius", "goal", "boundary", "mesh", "map", "x", "legs", "domain", "pose", "{", "}", "'", "#",
          ":", "- ", "image", "resolution", "origin", "negate", "mode", "raw", "scale"]


def mission_text() -> str:
    """The wall course with absolute paths, so it can be written anywhere."""
    return relocated_mission_text("wall_course")


def map_image() -> bytes:
    """A 40 x 30 pixel map_server image (PGM): a room with one wall, free elsewhere."""
    from PIL import Image

    img = np.full((30, 40), 254, np.uint8)
    img[0, :] = img[-1, :] = img[:, 0] = img[:, -1] = 0
    img[10:30, 18:21] = 0
    buf = io.BytesIO()
    Image.fromarray(img).save(buf, format="PPM")
    return buf.getvalue()


def mutations(text: str):
    """Random edits of ``text``: delete, insert tokens, replace a number, duplicate a line."""
    lines = text.splitlines(keepends=True)

    @st.composite
    def mutated(draw):
        s = text
        for _ in range(draw(st.integers(1, 4))):
            kind = draw(st.sampled_from(["delete", "insert", "number", "line"]))
            i = draw(st.integers(0, max(0, len(s) - 1)))
            if kind == "delete":
                s = s[:i] + s[i + draw(st.integers(1, 8)):]
            elif kind == "insert":
                s = s[:i] + draw(st.sampled_from(TOKENS)) + s[i:]
            elif kind == "number":
                s = s[:i] + str(draw(st.one_of(st.integers(-10**6, 10**6), st.floats(allow_nan=True)))) + s[i:]
            else:
                s = s + draw(st.sampled_from(lines))
        return s

    return mutated()


def damaged(data: bytes, npz: bool = True):
    """``data`` with flipped bits, truncated, replaced by garbage, or (an ``.npz``) with arrays
    swapped or retyped."""
    kinds = ["flip", "truncate", "garbage"] + (["swap", "retype"] if npz else [])

    @st.composite
    def strat(draw):
        kind = draw(st.sampled_from(kinds))
        if kind == "flip":
            b = bytearray(data)
            for _ in range(draw(st.integers(1, 5))):
                i = draw(st.integers(0, len(b) - 1))
                b[i] ^= 1 << draw(st.integers(0, 7))
            return bytes(b)
        if kind == "truncate":
            return data[: draw(st.integers(0, len(data) - 1))]
        if kind == "garbage":
            return draw(st.binary(max_size=2000))
        with zipfile.ZipFile(io.BytesIO(data)) as z:
            arrays = {n[:-4]: np.load(io.BytesIO(z.read(n)), allow_pickle=False) for n in z.namelist()}
        names = sorted(arrays)
        a, b = draw(st.sampled_from(names)), draw(st.sampled_from(names))
        if kind == "swap":
            arrays[a], arrays[b] = arrays[b], arrays[a]
        else:
            arrays[a] = arrays[a].astype(draw(st.sampled_from([np.float32, np.int64, np.uint8, np.float16])))
        out = io.BytesIO()
        np.savez(out, **arrays)
        return out.getvalue()

    return strat()


def log_rows():
    """Identification logs: a header and rows of random cells."""
    cell = st.one_of(st.text(max_size=6), st.floats(allow_nan=True).map(str), st.integers(-5, 5).map(str))
    header = st.sampled_from(["run,t,x,y,theta,command", "run,t,x,y,theta", "t,x,y,theta,command,run", ""])
    return st.tuples(header, st.lists(st.lists(cell, max_size=8), max_size=30)).map(
        lambda hr: hr[0] + "\n" + "\n".join(",".join(r) for r in hr[1]) + "\n")


def datagrams():
    return st.one_of(st.text(max_size=60), st.lists(st.floats(allow_nan=True), max_size=6).map(
        lambda v: ",".join(map(str, v))))


def one_line(exc: Exception) -> bool:
    msg = str(exc)
    return bool(msg) and "\n" not in msg.strip()


def read_all(load, path):
    """The property's reader: a valid object, or the ``SrhcError`` it raised (never re-raised)."""
    try:
        return load(path)
    except SrhcError as exc:
        return exc


def _bundle_and_fields(path):
    from srhc_pde.core.bundle import load_bundle

    b = load_bundle(path)
    for leg in b.legs:  # fields load late: each is valid or refused
        leg.field
    return b


def readers(field_bytes: bytes, bundle_bytes: bytes, lab_folder) -> dict:
    """``name → (strategy, read(folder, drawn) -> object or refusal)`` for every reader of the package;
    the valid lab files the lab readers' strategies damage are written to ``lab_folder``."""
    from srhc_robot.transports import parse_pose

    from srhc_pde.core.commands import load_profile
    from srhc_pde.formats.domainfile import load_domain, read_boundary_mesh
    from srhc_pde.lab.readers import read_logs
    from srhc_pde.lab.readers import read_lab_logs
    from srhc_pde.missions.mission import load_mission
    from srhc_pde.planning.arena import load_arena, read_map_server

    def file(name, load):
        """Write the drawn text or bytes to ``name`` in the folder, then read it."""
        def read(folder, content):
            path = Path(folder) / name
            (path.write_bytes if isinstance(content, bytes) else path.write_text)(content)
            return read_all(load, path)
        return read

    def map_yaml(folder, text):
        (Path(folder) / "m.pgm").write_bytes(image)
        return file("m.yaml", read_map_server)(folder, text)

    def map_pgm(folder, blob):
        (Path(folder) / "m.yaml").write_text(MAP_YAML)
        (Path(folder) / "m.pgm").write_bytes(blob)
        return read_all(read_map_server, Path(folder) / "m.yaml")

    def datagram(folder, line):
        try:
            return parse_pose(line)
        except ValueError as exc:
            return exc

    image = map_image()
    lab = lab_files(lab_folder)
    bag_opts = {"topic": "/vicon/octoroach", "command_topic": "/octoroach/command"}
    return {
        "domain TOML": (mutations(DOMAIN), file("f.toml", load_domain)),
        "arena TOML": (mutations(ARENA), file("f.toml", load_arena)),
        "profile TOML": (mutations((MESHES / "profiles" / "octoroach.toml").read_text()),
                         file("f.toml", load_profile)),
        "mission TOML": (mutations(mission_text()), file("f.toml", load_mission)),
        "boundary mesh (.msh)": (damaged((MESHES / "straight.msh").read_bytes(), npz=False),
                                 file("f.msh", read_boundary_mesh)),
        "map_server YAML": (mutations(MAP_YAML), map_yaml),
        "map_server image": (damaged(image, npz=False), map_pgm),
        "field .npz": (damaged(field_bytes), file("f.npz", Field.load)),
        "bundle .npz": (damaged(bundle_bytes), file("b.npz", _bundle_and_fields)),
        "identification log": (log_rows(), file("log.csv", lambda p: read_logs([p]))),
        "Motive CSV": (mutations(lab["motive"].read_text()),
                       file("m.csv", lambda p: read_lab_logs([p], body="octoroach", label="Straight"))),
        "Vicon CSV": (mutations(lab["vicon"].read_text()),
                      file("v.csv", lambda p: read_lab_logs([p], body="octoroach", label="Straight"))),
        "runtime log": (mutations(lab["runtime"].read_text()), file("r.csv", lambda p: read_lab_logs([p]))),
        "ROS 1 bag": (damaged(lab["ros1"].read_bytes(), npz=False),
                      file("r.bag", lambda p: read_lab_logs([p], **bag_opts))),
        "MCAP bag": (damaged(lab["mcap"].read_bytes(), npz=False),
                     file("r.mcap", lambda p: read_lab_logs([p], **bag_opts))),
        "pose datagram": (datagrams(), datagram),
    }


def lab_files(folder) -> dict:
    """Small valid lab files (one 1 s run at 50 Hz) in ``folder``: Motive, Vicon, runtime log, ROS 1 bag,
    bare MCAP."""
    from validation.labfiles import trajectories, write_bag, write_motive, write_runtime_log, write_vicon

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    runs = trajectories(seed=0, n_runs=1, duration=1.0)[:1]
    return {"motive": write_motive(folder / "m.csv", runs), "vicon": write_vicon(folder / "v.csv", runs),
            "runtime": write_runtime_log(folder / "r.csv", runs), "ros1": write_bag(folder / "r.bag", runs, ros1=True),
            "mcap": next(write_bag(folder / "m2", runs, storage="mcap").glob("*.mcap"))}


def field_and_bundle_bytes(folder, fields=None, model=None) -> tuple[bytes, bytes]:
    """The bytes of a saved straight field (with a 2 mm goal patch, so that the patch's arrays and
    metadata are fuzzed too) and of a bundle of the straight then left legs; the fields are
    ``fields`` or solved coarse (h = 4 mm, nθ = 16)."""
    import srhc_pde
    from srhc_pde.core.bundle import write_bundle
    from srhc_pde.core.commands import load_profile
    from srhc_pde.core.geometry import Pose
    from srhc_pde.core.legs import Leg
    from srhc_pde.formats.domainfile import load_domain

    model = model or srhc_pde.DubinsModel(v=20.0, sigma=0.25)
    if fields is None:
        fields = {n: srhc_pde.solve_field(load_domain(n), model, h=4.0, n_theta=16) for n in ("straight", "left")}
    folder = Path(folder)
    srhc_pde.add_goal_patch(fields["straight"], model, srhc_pde.GoalPatch(2.0)).save(folder / "f.npz")
    legs = [Leg(fields["straight"], Pose(0.0, 0.0, 0.0)), Leg(fields["left"], Pose(200.0, 0.0, 0.0))]
    write_bundle(folder / "b.npz", legs, load_profile("octoroach"), model, (0.0, 0.0, 0.0), 3.0)
    return (folder / "f.npz").read_bytes(), (folder / "b.npz").read_bytes()
