"""Controller bundles: everything the robot needs to run a mission, in one checksummed file.

A bundle is an ``.npz`` written without pickle and read with numpy alone (the robot runtime
imports this module). Contents:

``manifest``
    UTF-8 JSON as bytes: format and version, package version, mission name, start, model,
    feedback rate, robot profile, and per leg its placement and the index of its field;
    per field its domain (polygon, holes, goal) and grid.
``field<i>_omega``
    ω* at the nodes, float16 (rad/s; values beyond ±60 000 saturate, far outside every
    command threshold).
``field<i>_g``
    g at the nodes, uint16 scaled by 65535 (resolution 1.5e-5), used by the boundary-aware
    evaluation near walls.
``field<i>_labels``
    node classes, int8.
``field<i>_policy``
    only for ``max_success`` missions: the best command index per node, int8.
``checksum``
    SHA-256 over the manifest and every array, as bytes.

Fields shared by several legs (the wall course uses Straight three times) are stored once.
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np

from .commands import RobotProfile
from .controller import SwitchingController
from .domain import Domain
from .errors import SrhcError
from .field import Field
from .files import array_digest, atomic_write
from .geometry import Pose
from .grid import Grid
from .legs import Leg
from .model import DubinsModel

__all__ = ["BundleError", "Bundle", "write_bundle", "load_bundle", "FORMAT"]

FORMAT = "srhc-pde-bundle"
VERSION = 1


class BundleError(SrhcError, OSError):
    """A bundle that is missing, truncated, corrupted, tampered with or not a bundle."""


class Bundle:
    """A loaded bundle: ``legs``, ``profile``, ``model``, ``start``, ``feedback_hz``, ``manifest``."""

    def __init__(self, legs, profile, model, start, feedback_hz, manifest):
        self.legs, self.profile, self.model = legs, profile, model
        self.start, self.feedback_hz, self.manifest = start, feedback_hz, manifest

    def controller(self) -> SwitchingController:
        """A fresh controller over the bundle's legs."""
        return SwitchingController(self.legs, self.profile)


def write_bundle(path, legs, profile: RobotProfile, model: DubinsModel, start, feedback_hz: float,
                 mission_name: str = "", package_version: str = "") -> Path:
    """Write a bundle for ``legs`` (sequence of :class:`~srhc_pde.controller.Leg`). Atomic."""
    fields, index, leg_entries = [], {}, []
    for leg in legs:
        key = id(leg.field)  # chained best-policy fields differ per leg; plain fields are shared
        if key not in index:
            index[key] = len(fields)
            fields.append(leg.field)
        leg_entries.append({"field": index[key], "pose": [leg.pose.x, leg.pose.y, leg.pose.phi], "name": leg.name})
    arrays = {}
    field_entries = []
    for i, f in enumerate(fields):
        arrays[f"field{i}_omega"] = np.clip(f.omega_nodes, -6e4, 6e4).astype(np.float16)
        arrays[f"field{i}_g"] = np.round(np.clip(f.g, 0, 1) * 65535).astype(np.uint16)
        arrays[f"field{i}_labels"] = f.labels.astype(np.int8)
        if f.policy is not None:
            arrays[f"field{i}_policy"] = f.policy.astype(np.int8)
        field_entries.append({"domain": f.domain.describe(), "grid": f.grid.describe(),
                              "scheme": f.meta.get("scheme"), "model": f.meta.get("model")})
    manifest = {"format": FORMAT, "version": VERSION, "package_version": package_version, "mission": mission_name,
                "start": list(start), "model": model.describe(), "feedback_hz": feedback_hz,
                "profile": profile.describe(), "legs": leg_entries, "fields": field_entries}
    mbytes = json.dumps(manifest).encode("utf-8")
    arrays["manifest"] = np.frombuffer(mbytes, dtype=np.uint8)
    digest = array_digest(mbytes, {k: v for k, v in arrays.items() if k != "manifest"})
    arrays["checksum"] = np.frombuffer(digest, dtype=np.uint8)
    path = Path(path)
    try:
        atomic_write(path, lambda tmp: np.savez_compressed(tmp, **arrays))
    except OSError as exc:
        raise BundleError(f"{path}: cannot write bundle ({exc.strerror or exc})") from None
    return path


def load_bundle(path) -> Bundle:
    """Read and verify a bundle (numpy and the standard library only).

    Raises
    ------
    BundleError
        Missing, truncated, corrupted, tampered or foreign file; the message names the file.
    """
    path = Path(path)
    if not path.is_file():
        raise BundleError(f"{path}: bundle not found")
    try:
        with np.load(path, allow_pickle=False) as z:
            names = set(z.files)
            if not {"manifest", "checksum"} <= names:
                raise BundleError(f"{path}: not a srhc-pde bundle (no manifest)")
            arrays = {k: z[k] for k in sorted(names)}
    except BundleError:
        raise
    except (zipfile.BadZipFile, ValueError, OSError, EOFError, KeyError, EOFError) as exc:
        raise BundleError(f"{path}: not a readable bundle ({type(exc).__name__}: {exc})") from None
    mbytes = arrays.pop("manifest").tobytes()
    stored = arrays.pop("checksum").tobytes()
    if array_digest(mbytes, arrays) != stored:
        raise BundleError(f"{path}: checksum mismatch: the bundle is corrupted or was modified")
    try:
        m = json.loads(mbytes.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise BundleError(f"{path}: bad manifest ({exc})") from None
    if m.get("format") != FORMAT or m.get("version") != VERSION:
        raise BundleError(f"{path}: not a srhc-pde bundle of version {VERSION} "
                          f"(format {m.get('format')!r}, version {m.get('version')!r})")
    try:
        model = DubinsModel(m["model"]["v"], m["model"]["sigma"])
        profile = RobotProfile.from_description(m["profile"], source=str(path))
        fields = []
        for i, fe in enumerate(m["fields"]):
            grid = Grid(**fe["grid"])
            # 16 bits a value in memory too (the robot has little RAM); arithmetic upcasts
            g = (arrays.pop(f"field{i}_g") * np.float32(1 / 65535)).astype(np.float16)
            om = arrays.pop(f"field{i}_omega")
            labels = arrays.pop(f"field{i}_labels")
            policy = arrays.pop(f"field{i}_policy", None)
            if g.shape != grid.shape or om.shape != grid.shape or labels.shape != grid.shape[:2]:
                raise BundleError(f"{path}: field {i} arrays do not match its grid {grid.shape}")
            meta = {"model": fe.get("model") or m["model"], "scheme": fe.get("scheme"), "method": "bundle"}
            fields.append(Field(Domain.from_description(fe["domain"]), grid, g, om, labels, meta, policy))
        legs = [Leg(fields[le["field"]], Pose(*le["pose"]), le.get("name", "")) for le in m["legs"]]
    except BundleError:
        raise
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise BundleError(f"{path}: bad bundle contents ({type(exc).__name__}: {exc})") from None
    return Bundle(legs, profile, model, tuple(m["start"]), float(m["feedback_hz"]), m)
