"""Committed results know what they measured: every result JSON is stamped with its commit and
scheme revision, and the READMEs flag a cited result that an older scheme revision produced."""

import json
import re

import pytest

from srhc_pde.numerics.assembly import SCHEME_REVISION
from validation.common import RESULTS, ROOT, stamp

DOCS = [ROOT / "README.md", ROOT / "validation" / "README.md"]
#: A result named in a line: its JSON, or the script (``validation/X.py``, ``validation.X``) that writes it.
CITATION = re.compile(r"(?:validation/)?results/(\w+)\.json|validation[/.](\w+)(?:\.py)?\b|^\| `(\w+)\.py`")


def results() -> dict[str, dict]:
    return {p.stem: json.loads(p.read_text()) for p in RESULTS.glob("*.json")}


def stale_citations(lines, docs_results: dict[str, dict], revision: int) -> list[str]:
    """Lines that cite a result measured at an older scheme revision than ``revision`` (one whose
    numbers depend on the scheme) without the word "stale"."""
    bad = []
    for where, line in lines:
        for m in CITATION.finditer(line):
            name = next(g for g in m.groups() if g)
            res = docs_results.get(name)
            if res is None or not res.get("depends_on_scheme", True):
                continue
            if res.get("scheme_revision", 0) < revision and "stale" not in line.lower():
                bad.append(f"{where}: cites {name} (scheme revision {res.get('scheme_revision')}, now {revision})")
    return bad


def doc_lines():
    return [(f"{doc.relative_to(ROOT)}:{i}", line) for doc in DOCS for i, line in enumerate(doc.read_text().splitlines(), 1)]


def test_every_result_is_stamped():
    found = results()
    assert len(found) > 10
    for name, doc in found.items():
        assert doc.get("commit"), name
        assert isinstance(doc.get("scheme_revision"), int), f"{name}.json has no scheme_revision"
        assert isinstance(doc.get("depends_on_scheme"), bool), f"{name}.json does not say whether it depends on the scheme"


def test_the_readmes_cite_only_existing_results():
    found = results()
    for where, line in doc_lines():
        for name in re.findall(r"(?:validation/)?results/(\w+)\.json", line):
            assert name in found, f"{where}: cites results/{name}.json, which is not committed"


def test_the_readmes_flag_stale_results():
    bad = stale_citations(doc_lines(), results(), SCHEME_REVISION)
    assert not bad, "\n".join(bad)


def test_the_staleness_check_can_fail():
    res = {"old": {"scheme_revision": SCHEME_REVISION - 1, "depends_on_scheme": True},
           "timing": {"scheme_revision": SCHEME_REVISION - 1, "depends_on_scheme": False},
           "new": {"scheme_revision": SCHEME_REVISION, "depends_on_scheme": True}}
    lines = [("a", "see `validation/results/old.json`"), ("b", "measured by `python -m validation.old`"),
             ("c", "`validation/results/old.json` (stale: revision 2)"), ("d", "`validation/results/new.json`"),
             ("e", "`validation/results/timing.json`"), ("f", "| `old.py` | what | `results/old.json` |")]
    assert [b.split(":")[0] for b in stale_citations(lines, res, SCHEME_REVISION)] == ["a", "b", "f", "f"]


@pytest.mark.parametrize("depends", [True, False])
def test_stamp_names_the_revision_and_commit(depends):
    doc = stamp("x", {"rows": []}, depends_on_scheme=depends)
    assert doc["scheme_revision"] == SCHEME_REVISION and doc["depends_on_scheme"] is depends
    assert doc["commit"] and doc["rows"] == [] and doc["benchmark"] == "x"
