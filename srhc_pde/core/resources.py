"""Built-in files: the canonical domains, the wall-course mission, robot profiles, the Monte Carlo reference.

They ship inside the package (``srhc_pde.meshes`` is the repository's ``meshes/`` folder,
``srhc_pde.reference`` its ``validation/reference/``) and are read with :mod:`importlib.resources`,
so an installed wheel finds them wherever it runs. Wherever the package takes a domain, mission
or profile file, a built-in name works too (``srhc-pde check straight``, ``--profile octoroach``):
an existing path wins, then the built-in of that name.
"""

from __future__ import annotations

from importlib import metadata, resources
from pathlib import Path

from .errors import ArgumentError

__all__ = ["BUILTIN", "builtin_names", "builtin_path", "locate", "hint", "reference_path", "package_version"]

#: kind → (package, subfolder, names)
BUILTIN = {
    "domain": ("srhc_pde.meshes", "", ("straight", "left", "right")),
    "mission": ("srhc_pde.meshes", "", ("wall_course",)),
    "profile": ("srhc_pde.meshes", "profiles", ("octoroach", "octoroach_slow")),
}


def _folder(package: str, sub: str) -> Path:
    root = resources.files(package)
    folder = root / sub if sub else root
    # wheels install unpacked, so the resources are real files (domain files name mesh files beside them)
    return Path(str(folder))


def builtin_names(kind: str) -> tuple[str, ...]:
    """Names of the built-in files of ``kind`` (``"domain"``, ``"mission"`` or ``"profile"``)."""
    if kind not in BUILTIN:
        raise ArgumentError(f"unknown kind of built-in file {kind!r}; valid kinds: {', '.join(BUILTIN)}")
    return BUILTIN[kind][2]


def builtin_path(kind: str, name: str) -> Path:
    """The installed file of built-in ``name`` of ``kind`` (a ``.toml``)."""
    package, sub, names = BUILTIN[kind]
    if name not in names:
        raise ArgumentError(f"no built-in {kind} {name!r}; built-in {kind}s: {', '.join(names)}")
    return _folder(package, sub) / f"{name}.toml"


def locate(path, kind: str) -> Path:
    """``path`` if it exists (or looks like a file path), else the built-in ``kind`` of that name.

    A name that is neither comes back unchanged, so the loader reports it as not found (and
    :func:`hint` names the built-ins).
    """
    p = Path(path)
    if p.exists() or str(path) not in builtin_names(kind):
        return p
    return builtin_path(kind, str(path))


def hint(kind: str) -> str:
    """`` (built-in domains: straight, left, right)`` — for not-found messages."""
    return f" (built-in {kind}s: {', '.join(builtin_names(kind))})"


def reference_path(domain: str) -> Path:
    """The committed Monte Carlo reference of a canonical domain (``mc_<domain>.json``)."""
    return _folder("srhc_pde.reference", "") / f"mc_{domain}.json"


def package_version() -> str:
    """The installed package's version (``0+unknown`` in a source tree that is not installed)."""
    try:
        return metadata.version("srhc-pde")
    except metadata.PackageNotFoundError:
        return "0+unknown"
