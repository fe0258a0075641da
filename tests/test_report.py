"""`srhc-pde validate --quick` end to end: the files exist and the JSON has what the report shows."""

import json

import pytest

from srhc_pde.cli import main
from srhc_pde.missions.comparison import COLUMNS


@pytest.mark.slow  # 2.5 minutes; CI runs the slow tests too, and validate --quick from the installed wheel
def test_validate_quick(tmp_path, capsys):
    out = tmp_path / "rep"
    assert main(["validate", "--quick", "-o", str(out), "--goal-patch-h", "0.5"]) == 0
    doc = json.loads((out / "report.json").read_text())
    md = (out / "report.md").read_text()
    for name in ("straight", "left", "right"):
        a = doc["pde_vs_mc"][name]
        assert {"rms_far", "max_far", "max_near", "inside99", "states", "unknowns", "solve_s"} <= set(a)
        assert a["states"] >= 50 and a["mc_paths"] >= 20000
        assert f"| {name} |" in md
        gp = doc["pde_vs_mc_goal_patch"][name]  # the same fields with a 0.5 mm goal patch: its own rows
        assert gp["patch_unknowns"] > 0 and f"| {name} + goal patch |" in md
        assert gp["max_near_goal"] < a["max_near_goal"] and gp["rms_far"] <= a["rms_far"] + 1e-4
        assert (out / f"figure4_{name}.png").stat().st_size > 0
    c = doc["convergence"]["straight"]
    assert len(c["rms_vs_h"]) == len(c["h"]) >= 2 and "order_h" in c and "order_dtheta" in c
    hl = doc["accuracy_per_cost"]["headline"]
    assert {"cost_ratio", "mc500_rms", "pde_rms", "mc500_projected_s", "pde_wall_s"} <= set(hl)
    assert any(p["n_paths"] == 500 for p in doc["accuracy_per_cost"]["montecarlo"])
    assert f"{hl['cost_ratio']:,.0f}x" in md
    for png in ("pde_vs_mc.png", "convergence_h.png", "convergence_theta.png", "accuracy_per_cost.png"):
        assert (out / png).read_bytes()[:4] == b"\x89PNG"
    assert "headline" in capsys.readouterr().out
    # 6. controllers on the wall course, both profiles
    ctl = doc["controllers"]
    assert [p["profile"] for p in ctl["profiles"]] == ["octoroach", "octoroach-slow"]
    assert "## 6. Controllers on the wall_course mission" in md
    for p in ctl["profiles"]:
        assert len(p["legs"]) == 5 and f"Profile `{p['profile']}`" in md
        for row in p["legs"] + [p["mission"]]:
            assert {key for key, _ in COLUMNS} <= set(row)
            # the optimum dominates the quantized-omega* policy on the same grid (same chain)
            assert row["p_star"] >= row["omega_pde"] - 1e-7
            for key, _ in COLUMNS[2:]:
                lo, hi = row[key]["ci95"]
                assert 0.0 <= lo <= row[key]["p"] <= hi <= 1.0
