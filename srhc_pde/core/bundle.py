"""Controller bundles: everything the robot needs to run a mission, in one checksummed file.

A bundle is an ``.npz`` written without pickle and read with numpy and the standard library
alone (the robot runtime imports this module). It holds only what the controller turns into
commands, and the robot keeps only the current leg and the next in memory:

``manifest``
    UTF-8 JSON as bytes: format and version, package version, mission name, start, model,
    feedback rate, robot profile, per leg its placement and the index of its field, per field
    its domain (polygon, holes, goal), grid, and the SHA-256 of each of its arrays.
``checksum``
    SHA-256 of the manifest, as bytes (checked on loading). Each field's stored arrays are
    checked against the manifest's digests by :meth:`Bundle.verify` (every record, hashing the
    stored bytes without decoding them: ``srhc-robot`` and ``srhc-pde info`` run it before
    anything else) and again when the field is decoded.
``field<i>_labels``
    node classes, int8 (nx, ny).
``field<i>_omega``
    ω* at the interior nodes only, float16 (the controller's precision; values beyond ±60 000
    saturate, far outside every command threshold), as the LZMA-compressed bytes of the
    θ-differences of the float16 bit patterns, high bytes then low bytes: smooth in θ, they
    compress to a third of plain deflate.
``field<i>_g``
    g (uint16, scaled by 65535) at the interior nodes the boundary-aware evaluation can reach —
    within three cells of a non-interior node — encoded the same way; elsewhere the loaded g is
    NaN, never read. Best-policy fields keep g at every interior node (the policy's corner rule
    reads it) and their ``field<i>_policy`` (int8 per interior node).

Fields shared by several legs (the wall course uses Straight three times) are stored once.
"""

from __future__ import annotations

import hashlib
import json
import lzma
import threading
import zipfile
from pathlib import Path

import numpy as np

from .commands import RobotProfile
from .controller import SwitchingController
from .domain import Domain
from .errors import SrhcError, one_line
from .field import Field
from .files import atomic_write, read_npy
from .geometry import Pose
from .grid import GOAL, INTERIOR, Grid
from .model import DubinsModel

__all__ = ["BundleError", "Bundle", "BundleLegs", "write_bundle", "load_bundle", "FORMAT", "G_REACH_CELLS"]

FORMAT = "srhc-pde-bundle"
VERSION = 2
#: How far (cells) from a non-interior node the boundary-aware evaluation reads g.
G_REACH_CELLS = 3


class BundleError(SrhcError, OSError):
    """A bundle that is missing, truncated, corrupted, tampered with or not a bundle."""


def _digest(a: np.ndarray) -> str:
    a = np.ascontiguousarray(a)
    return hashlib.sha256(str(a.dtype).encode() + str(a.shape).encode() + a.tobytes()).hexdigest()


def _encode(values: np.ndarray, n_theta: int, preset: int = 6) -> np.ndarray:
    """16-bit values, rows of ``n_theta`` headings → LZMA bytes of their θ-differences (lossless,
    modulo 2^16), high-byte plane then low-byte plane, each heading-major (node after node at one
    heading: neighbours in the stream are neighbours in space). ``preset``: LZMA's (0–9)."""
    u = np.ascontiguousarray(values).view(np.uint16).reshape(-1, n_theta)
    d = np.diff(u, axis=1, prepend=np.zeros((len(u), 1), np.uint16))
    planes = d.view(np.uint8).reshape(len(u), n_theta, 2)
    stream = np.concatenate([planes[:, :, 1].T.ravel(), planes[:, :, 0].T.ravel()])
    return np.frombuffer(lzma.compress(stream.tobytes(), preset=preset), dtype=np.uint8)


def _unlzma(data: np.ndarray, n: int) -> bytes:
    """The ``n`` bytes LZMA-compressed in ``data``; ``ValueError`` if it holds another amount (never
    decompressing more than ``n`` bytes)."""
    d = lzma.LZMADecompressor()
    raw = d.decompress(data.tobytes(), max_length=n)
    if len(raw) != n or not d.eof:
        raise ValueError(f"a compressed array does not hold the {n} bytes its grid needs")
    return raw


def _decode(data: np.ndarray, n_theta: int, dtype, rows: int) -> np.ndarray:
    """Inverse of :func:`_encode`: ``(rows · n_theta,)`` values of ``dtype``."""
    raw = np.frombuffer(_unlzma(data, 2 * rows * n_theta), dtype=np.uint8)
    planes = np.empty((rows, n_theta, 2), np.uint8)
    planes[:, :, 1] = raw[: rows * n_theta].reshape(n_theta, rows).T
    planes[:, :, 0] = raw[rows * n_theta:].reshape(n_theta, rows).T
    u = np.cumsum(planes.view(np.uint16).reshape(rows, n_theta), axis=1, dtype=np.uint16)
    return u.view(dtype).ravel()


def _g_rows(labels: np.ndarray, full: bool) -> np.ndarray:
    """Mask over the interior planar nodes (ravelled order) whose g the bundle keeps."""
    interior = labels == INTERIOR
    if full:
        return interior[interior]
    near = ~interior
    for _ in range(G_REACH_CELLS):  # Chebyshev dilation, numpy only
        p = np.pad(near, 1)
        near = np.zeros_like(near)
        for di in (0, 1, 2):
            for dj in (0, 1, 2):
                near |= p[di:di + labels.shape[0], dj:dj + labels.shape[1]]
    return (near & interior)[interior]


def write_bundle(path, legs, profile: RobotProfile, model: DubinsModel, start, feedback_hz: float,
                 mission_name: str = "", package_version: str = "", preset: int = 6) -> Path:
    """Write a bundle for ``legs`` (sequence of :class:`~srhc_pde.core.legs.Leg`). Atomic.

    ``preset``: the LZMA preset of the field arrays (the ground station's leg records use 1: a
    quarter of the time of 6 for about 5 % more bytes; any preset reads the same)."""
    fields, index, leg_entries = [], {}, []
    for leg in legs:
        key = id(leg.field)  # chained best-policy fields differ per leg; plain fields are shared
        if key not in index:
            index[key] = len(fields)
            fields.append(leg.field)
        leg_entries.append({"field": index[key], "pose": [leg.pose.x, leg.pose.y, leg.pose.phi], "name": leg.name})
    arrays, field_entries = {}, []
    for i, f in enumerate(fields):
        nt = f.grid.n_theta
        interior = (f.labels == INTERIOR).ravel()
        om = np.clip(f.omega_nodes, -6e4, 6e4).astype(np.float16).reshape(-1, nt)[interior]
        g = np.round(np.clip(f.g, 0, 1) * 65535).astype(np.uint16).reshape(-1, nt)[interior]
        g = g[_g_rows(f.labels, f.policy is not None)]
        a = {f"field{i}_labels": f.labels.astype(np.int8), f"field{i}_omega": _encode(om, nt, preset),
             f"field{i}_g": _encode(g, nt, preset)}
        if f.policy is not None:
            a[f"field{i}_policy"] = np.frombuffer(lzma.compress(
                f.policy.astype(np.int8).reshape(-1, nt)[interior].tobytes(), preset=preset), dtype=np.uint8)
        arrays.update(a)
        field_entries.append({"domain": f.domain.describe(), "grid": f.grid.describe(),
                              "scheme": f.meta.get("scheme"), "model": f.meta.get("model"),
                              "policy": f.policy is not None, "digests": {k: _digest(v) for k, v in a.items()}})
    manifest = {"format": FORMAT, "version": VERSION, "package_version": package_version, "mission": mission_name,
                "start": list(start), "model": model.describe(), "feedback_hz": feedback_hz,
                "profile": profile.describe(), "legs": leg_entries, "fields": field_entries}
    mbytes = json.dumps(manifest).encode("utf-8")
    arrays["manifest"] = np.frombuffer(mbytes, dtype=np.uint8)
    arrays["checksum"] = np.frombuffer(hashlib.sha256(mbytes).digest(), dtype=np.uint8)
    path = Path(path)
    try:
        atomic_write(path, lambda tmp: np.savez(tmp, **arrays))  # the field arrays are compressed already
    except OSError as exc:
        raise BundleError(f"{path}: cannot write bundle ({exc.strerror or exc})") from None
    return path


class _BundleLeg:
    """A leg whose field the bundle loads when it is first asked for."""

    def __init__(self, store: "BundleLegs", index: int, pose: Pose, name: str):
        self._store, self.index, self.pose, self.name = store, index, pose, name

    @property
    def field(self) -> Field:
        return self._store.field_of(self.index)

    @property
    def domain(self) -> Domain:
        """The leg's domain (from the manifest: no field is loaded)."""
        return self._store.domain_of(self._store.field_index(self.index))

    def goal_world(self) -> tuple[float, float]:
        """The goal centre in world coordinates (mm)."""
        p = self.pose.points_to_world(np.array([self.domain.goal.center]))[0]
        return float(p[0]), float(p[1])


class BundleLegs:
    """The legs of a bundle, as a sequence; a leg's field is read (and verified) on first use, and
    only the most recent one stays here (the controller holds the current leg's and prepares the
    next on a background thread: ``decodes_on_use``, so that no control step waits for a decode)."""

    #: fields kept once used
    keep = 1
    #: tells :class:`~srhc_pde.core.controller.SwitchingController` to prepare legs in the background
    decodes_on_use = True

    def __init__(self, path: Path, zf: zipfile.ZipFile, manifest: dict):
        self.path, self._zip, self.manifest = path, zf, manifest
        self._lock = threading.Lock()  # the dict below
        self._zip_lock = threading.Lock()
        self._fields: dict[int, Field] = {}  # field index → Field, most recent last
        self._domains = {}
        self._legs = [_BundleLeg(self, k, Pose(*le["pose"]), le.get("name", "")) for k, le in enumerate(manifest["legs"])]

    def __len__(self):
        return len(self._legs)

    def __getitem__(self, k):
        return self._legs[k]

    def __iter__(self):
        return iter(self._legs)

    def _stored(self, i: int) -> dict[str, np.ndarray]:
        """Field ``i``'s stored records (still encoded), each checked against its manifest digest."""
        fe = self.manifest["fields"][i]
        grid = Grid(**fe["grid"])
        names = [f"field{i}_labels", f"field{i}_omega", f"field{i}_g"] + ([f"field{i}_policy"] if fe["policy"] else [])
        arrays = {}
        with self._zip_lock:  # one reader of the zip file at a time
            for name in names:
                with self._zip.open(f"{name}.npy") as fh:
                    arrays[name] = read_npy(fh, grid.shape[:2] if name.endswith("_labels") else None)
        for name, a in arrays.items():
            if _digest(a) != fe["digests"].get(name):
                raise BundleError(f"{self.path}: field {i} ({fe['domain'].get('name')}): array {name} does not match "
                                  "its checksum: the bundle is corrupted")
        return arrays

    def verify(self, i: int) -> int:
        """Check field ``i``'s stored records against the manifest (no decoding); returns their bytes.

        Raises
        ------
        BundleError
            A record that is missing, unreadable or does not match its digest, naming the field.
        """
        return self._guarded(i, lambda: sum(a.nbytes for a in self._stored(i).values()))

    def _read(self, i: int) -> Field:
        fe = self.manifest["fields"][i]
        grid = Grid(**fe["grid"])
        nt = grid.n_theta
        arrays = self._stored(i)
        labels = arrays[f"field{i}_labels"]
        if labels.shape != grid.shape[:2]:
            raise BundleError(f"{self.path}: field {i} labels {labels.shape} do not match its grid {grid.shape}")
        interior = (labels == INTERIOR).ravel()
        n_int = int(interior.sum())
        omega = np.zeros((grid.nx * grid.ny, nt), np.float16)
        omega[interior] = _decode(arrays[f"field{i}_omega"], nt, np.float16, n_int).reshape(n_int, nt)
        # 16 bits a value in memory too (the robot has little RAM); arithmetic upcasts
        g = np.zeros((grid.nx * grid.ny, nt), np.float16)
        g[(labels == GOAL).ravel()] = 1.0
        rows = np.flatnonzero(interior)
        keep = _g_rows(labels, fe["policy"])
        g[rows[~keep]] = np.nan  # never read by the controller
        g[rows[keep]] = (_decode(arrays[f"field{i}_g"], nt, np.uint16, int(keep.sum())).reshape(-1, nt)
                         * np.float32(1 / 65535))
        policy = None
        if fe["policy"]:
            policy = np.full((grid.nx * grid.ny, nt), -1, np.int8)
            policy[interior] = np.frombuffer(_unlzma(arrays[f"field{i}_policy"], n_int * nt),
                                             np.int8).reshape(n_int, nt)
            policy = policy.reshape(grid.shape)
        meta = {"model": fe.get("model") or self.manifest["model"], "scheme": fe.get("scheme")}
        return Field(self.domain_of(i), grid, g.reshape(grid.shape), omega.reshape(grid.shape), labels, meta, policy,
                     method="bundle")

    def _guarded(self, i: int, work):
        try:
            return work()
        except BundleError:
            raise
        except Exception as exc:  # whatever a damaged zip, compressed stream or .npy header raises
            raise BundleError(f"{self.path}: field {i} is unreadable ({type(exc).__name__}: "
                              f"{one_line(exc)})") from None

    def decode(self, i: int) -> Field:
        """Field ``i``, read, verified and decoded now (not kept: :meth:`field_of` keeps it)."""
        return self._guarded(i, lambda: self._read(i))

    def field_index(self, leg: int) -> int:
        return int(self.manifest["legs"][leg]["field"])

    def domain_of(self, i: int) -> Domain:
        """Field ``i``'s domain, from the manifest."""
        with self._lock:
            if i not in self._domains:
                self._domains[i] = Domain.from_description(self.manifest["fields"][i]["domain"])
            return self._domains[i]

    def field_of(self, leg: int) -> Field:
        """The field of leg ``leg`` (from memory, or decoded now)."""
        i = self.field_index(leg)
        with self._lock:
            field = self._fields.pop(i, None)
        if field is None:
            field = self.decode(i)
        with self._lock:
            self._fields[i] = field  # most recent last
            while len(self._fields) > self.keep:
                self._fields.pop(next(iter(self._fields)))
        return field


class Bundle:
    """A loaded bundle: ``legs`` (a :class:`BundleLegs`), ``profile``, ``model``, ``start``,
    ``feedback_hz``, ``manifest``."""

    def __init__(self, legs, profile, model, start, feedback_hz, manifest):
        self.legs, self.profile, self.model = legs, profile, model
        self.start, self.feedback_hz, self.manifest = start, feedback_hz, manifest

    def controller(self) -> SwitchingController:
        """A fresh controller over the bundle's legs."""
        return SwitchingController(self.legs, self.profile)

    def verify(self) -> int:
        """Check every field's stored records against the manifest's SHA-256 digests, hashing the
        stored bytes (nothing is decoded); returns the bytes checked.

        Raises
        ------
        BundleError
            The first damaged record, naming the file and the field.
        """
        return sum(self.legs.verify(i) for i in range(len(self.manifest["fields"])))


def load_bundle(path) -> Bundle:
    """Open and verify a bundle (numpy and the standard library only); fields load when used.

    Raises
    ------
    BundleError
        Missing, truncated, corrupted, tampered or foreign file; the message names the file.
        A field whose arrays are corrupted is refused when it is loaded (naming the field).
    """
    path = Path(path)
    if not path.is_file():
        raise BundleError(f"{path}: bundle not found")
    try:
        zf = zipfile.ZipFile(path)
        names = set(zf.namelist())
        if not {"manifest.npy", "checksum.npy"} <= names:
            raise BundleError(f"{path}: not a srhc-pde bundle (no manifest)")
        with zf.open("manifest.npy") as fh:
            mbytes = read_npy(fh, max_bytes=1 << 24).tobytes()
        with zf.open("checksum.npy") as fh:
            stored = read_npy(fh, max_bytes=64).tobytes()
    except BundleError:
        raise
    except Exception as exc:  # whatever a damaged zip or .npy header raises
        raise BundleError(f"{path}: not a readable bundle ({type(exc).__name__}: {one_line(exc)})") from None
    if hashlib.sha256(mbytes).digest() != stored:
        raise BundleError(f"{path}: checksum mismatch: the bundle is corrupted or was modified")
    try:
        m = json.loads(mbytes.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise BundleError(f"{path}: bad manifest ({exc})") from None
    if m.get("format") != FORMAT or m.get("version") != VERSION:
        raise BundleError(f"{path}: not a srhc-pde bundle of version {VERSION} "
                          f"(format {m.get('format')!r}, version {m.get('version')!r}); export it again")
    try:
        model = DubinsModel(m["model"]["v"], m["model"]["sigma"])
        profile = RobotProfile.from_description(m["profile"], source=str(path))
        for le in m["legs"]:
            if not 0 <= int(le["field"]) < len(m["fields"]):
                raise BundleError(f"{path}: leg {le.get('name')!r} names field {le['field']}, not in the bundle")
            if not {f"field{int(le['field'])}_{k}.npy" for k in ("labels", "omega", "g")} <= names:
                raise BundleError(f"{path}: field {le['field']} arrays are missing")
        legs = BundleLegs(path, zf, m)
    except BundleError:
        raise
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise BundleError(f"{path}: bad bundle contents ({type(exc).__name__}: {exc})") from None
    return Bundle(legs, profile, model, tuple(m["start"]), float(m["feedback_hz"]), m)
