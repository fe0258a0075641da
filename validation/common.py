"""What the validation tools share: where results go, the commit, machine and scheme revision
each result measured, and the wall-course mission as a file that can be written anywhere.

Every result JSON carries ``commit``, ``machine``, ``scheme_revision`` (the
:data:`~srhc_pde.numerics.assembly.SCHEME_REVISION` it was measured with) and
``depends_on_scheme`` (whether its numbers change when the scheme does);
``tests/test_results.py`` fails when the README or ``validation/README.md`` cites a result of an
older scheme revision that depends on it without calling it stale.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

from srhc_pde.missions.mission import relocated_mission_text
from srhc_pde.numerics.assembly import SCHEME_REVISION

__all__ = ["ROOT", "RESULTS", "commit", "machine", "stamp", "save_result", "write_json", "wall_course_file",
           "run_in_tree", "scratch_dir", "SCHEME_REVISION"]

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "validation" / "results"


def commit(tree: Path = ROOT) -> str:
    """The commit checked out in ``tree`` (``-dirty`` when tracked files differ), or ``unknown``."""
    try:
        sha = subprocess.run(["git", "rev-parse", "HEAD"], cwd=tree, capture_output=True, text=True,
                             check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=tree, capture_output=True,
                               text=True).stdout.strip()
        return sha + ("-dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def run_in_tree(tree: Path, module: str, args: list) -> dict | None:
    """``python -m module args`` in a fresh process importing the package ``srhc_pde`` from
    ``tree`` (a checkout of another commit, or this one) and ``validation`` from this repository,
    so that both trees are measured by the same code: the JSON of its last output line with
    ``process_s`` (the whole process: interpreter start, imports, work, exit) added; None (its
    stderr shown) on failure."""
    import tempfile

    with tempfile.TemporaryDirectory(prefix="srhc_tree_") as only:
        os.symlink(Path(tree).resolve() / "srhc_pde", Path(only) / "srhc_pde")
        # -P: no current directory in front; the link's folder holds srhc_pde alone
        env = {**os.environ, "PYTHONPATH": os.pathsep.join([only, str(ROOT)])}
        t0 = time.perf_counter()
        out = subprocess.run([sys.executable, "-P", "-m", module, *map(str, args)], capture_output=True, text=True,
                             env=env, cwd=only)
        process_s = time.perf_counter() - t0
    if out.returncode != 0:
        print(out.stderr, file=sys.stderr)
        return None
    return {**json.loads(out.stdout.strip().splitlines()[-1]), "process_s": process_s}


def scratch_dir(prefix: str = "srhc_validation_") -> Path:
    """A new temporary folder, removed (with what is in it) when the process exits."""
    import atexit
    import shutil
    import tempfile

    path = Path(tempfile.mkdtemp(prefix=prefix))
    atexit.register(shutil.rmtree, path, True)
    return path


def machine() -> dict:
    """Python version, architecture and core count of this machine."""
    return {"python": platform.python_version(), "machine": platform.machine(), "cpus": os.cpu_count(),
            "processor": platform.processor() or platform.machine()}


def stamp(name: str, doc: dict, depends_on_scheme: bool = True) -> dict:
    """``doc`` with the benchmark's name, commit, machine and scheme revision in front."""
    return {"benchmark": name, "commit": commit(), "machine": machine(), "scheme_revision": SCHEME_REVISION,
            "depends_on_scheme": depends_on_scheme, **doc}


def write_json(path, doc: dict) -> Path:
    """Write ``doc`` as JSON at ``path`` atomically (a temporary file, then a rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(doc, indent=1))
    os.replace(tmp, path)
    print(f"wrote {path}")
    return path


def save_result(name: str, doc: dict, path=None, depends_on_scheme: bool = True) -> Path:
    """Write the stamped ``doc`` (:func:`stamp`) to ``path`` (default ``validation/results/<name>.json``)."""
    return write_json(RESULTS / f"{name}.json" if path is None else path, stamp(name, doc, depends_on_scheme))


def wall_course_file(work: Path, resolution: tuple[float, int] = (2.0, 32)) -> Path:
    """The wall-course mission at ``resolution`` written to ``work/wc.toml`` (absolute paths inside)."""
    path = Path(work) / "wc.toml"
    path.write_text(relocated_mission_text("wall_course", resolution=resolution))
    return path
