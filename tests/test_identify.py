"""Model identification from open-loop logs: recovery, interval coverage, bad logs, the CLI."""

import csv
import json

import numpy as np
import pytest
from conftest import ROOT

import srhc_pde
from srhc_pde.cli import main
from srhc_pde.core.commands import load_profile
from srhc_pde.lab.readers import LogError, read_logs
from srhc_pde.lab.identify import identify
from srhc_pde.montecarlo.paths import simulate_open_loop

TRUE = {"Straight": (0.0, 20.0), "Clockwise": (-0.2, 17.0), "Counter-clockwise": (0.2, 17.0)}
MODEL = srhc_pde.DubinsModel(20.0, 0.25)


def write_log(path, hz, seed, n_runs=20, duration=10.0, pos_noise=0.5, heading_noise=0.005, jitter=0.0,
              units="mm", angles="rad"):
    """Synthetic open-loop runs from the project's simulator, sampled at ``hz`` with pose noise
    (and, with ``jitter``, irregular sampling: each sample time moved by up to jitter/hz)."""
    rng = np.random.default_rng(seed)
    k = 1000.0 if units == "m" else 1.0
    a = np.degrees if angles == "deg" else (lambda v: v)
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["run", "t", "x", "y", "theta", "command"])
        for lab, (rate, speed) in TRUE.items():
            for r in range(n_runs):
                t, q = simulate_open_loop([0.0, 0.0, rng.uniform(-3, 3)], rate, speed, MODEL, duration, rng,
                                          dt=0.002, sample_dt=1 / hz)
                keep = np.ones(len(t), bool)
                if jitter:
                    keep = rng.random(len(t)) > jitter  # drop samples: irregular intervals and gaps
                    keep[0] = keep[-1] = True
                for ti, (x, y, th) in zip(t[keep], q[0][keep]):
                    th = (th + rng.normal(0, heading_noise) + np.pi) % (2 * np.pi) - np.pi
                    w.writerow([f"{lab}-{r}", f"{ti:.4f}", f"{(x + rng.normal(0, pos_noise)) / k:.6f}",
                                f"{(y + rng.normal(0, pos_noise)) / k:.6f}", f"{a(th):.6f}", lab])
    return path


def test_recovers_parameters_at_50hz(tmp_path):
    """The issue's case: 20 runs of 10 s per command at 50 Hz, 0.5 mm pose noise."""
    res = identify(read_logs([write_log(tmp_path / "log.csv", 50, seed=1)]))
    assert abs(res.v / 20.0 - 1) < 0.02, res.v
    assert abs(res.sigma / 0.25 - 1) < 0.10, res.sigma
    assert res.v_ci[0] <= 20.0 <= res.v_ci[1] and res.sigma_ci[0] <= 0.25 <= res.sigma_ci[1]
    for lab, (rate, speed) in TRUE.items():
        c = res.commands[lab]
        # the information limit: sd(rate) = sigma / sqrt(total time) = 0.25 / sqrt(200 s) = 0.018 rad/s
        assert abs(c["rate"] - rate) < 3 * 0.25 / np.sqrt(200), (lab, c["rate"])
        assert c["rate_ci"][0] - 0.005 <= rate <= c["rate_ci"][1] + 0.005
        assert abs(c["speed"] / speed - 1) < 0.02


@pytest.mark.parametrize("hz,jitter", [pytest.param(50, 0.0, marks=pytest.mark.slow), (3, 0.0),
                                       pytest.param(50, 0.3, marks=pytest.mark.slow)])
def test_interval_coverage_over_seeds(tmp_path, hz, jitter):
    """95 % bootstrap intervals cover the true v and sigma in at least 8 of 10 independent logs
    (at 95 % coverage fewer than 8 happens with probability about 1 %)."""
    cover_v = cover_s = cover_r = 0
    for seed in range(10):
        res = identify(read_logs([write_log(tmp_path / f"l{seed}.csv", hz, seed=100 + seed, n_runs=10,
                                            jitter=jitter)]), bootstrap=200, seed=seed)
        cover_v += res.v_ci[0] <= 20.0 <= res.v_ci[1]
        cover_s += res.sigma_ci[0] <= 0.25 <= res.sigma_ci[1]
        cover_r += res.commands["Clockwise"]["rate_ci"][0] <= -0.2 <= res.commands["Clockwise"]["rate_ci"][1]
    assert cover_v >= 8 and cover_s >= 8 and cover_r >= 8, (cover_v, cover_s, cover_r)


def test_units_and_angles_flags(tmp_path):
    log = write_log(tmp_path / "m.csv", 20, seed=3, n_runs=5, units="m", angles="deg")
    res = identify(read_logs([log], units="m", angles="deg"), bootstrap=50)
    assert abs(res.v - 20.0) < 0.5 and abs(res.sigma - 0.25) < 0.05


@pytest.mark.parametrize(
    "text,needle",
    [("run,t,x,y,command\n1,0,0,0,S\n", "missing column(s) theta"),
     ("run,t,x,y,theta,command\n1,0,0,0,0,S\n1,0.1,1,0,0,S\n1,0.05,2,0,0,S\n", "row 4, column 't'"),
     ("run,t,x,y,theta,command\n1,0,0,0,0,S\n1,0.1,abc,0,0,S\n", "row 3, column 'x': 'abc' is not a number"),
     ("run,t,x,y,theta,command\n" + "".join(f"1,{i},0,0,0,S\n" for i in range(3)), "3 samples; at least 5"),
     ("run,t,x,y,theta,command\n1,0,0,0,0,S\n1,1,0,0,0,T\n", "changes command"),
     ("run,t,x,y,theta,command\n1,0,0\n", "row 2 has 3 cells; the header has 6")],
)
def test_bad_logs(tmp_path, text, needle):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(LogError, match=needle.replace("(", r"\(").replace(")", r"\)")) as exc:
        read_logs([p])
    assert "bad.csv" in str(exc.value)


def test_identify_cli_profile_json_and_figure(tmp_path, capsys):
    log = write_log(tmp_path / "log.csv", 10, seed=4, n_runs=6)
    prof, js, fig = tmp_path / "p.toml", tmp_path / "r.json", tmp_path / "fig1.png"
    assert main(["identify", str(log), "-o", str(prof), "--json", str(js), "--figure", str(fig)]) == 0
    doc = json.loads(js.read_text())
    assert {"v", "sigma", "v_ci", "sigma_ci"} <= set(doc)
    assert {"rate", "speed", "rate_ci", "speed_ci"} <= set(doc["commands"]["Clockwise"])
    p = load_profile(prof)
    assert p.commands[p.names.index("Clockwise")].rate == pytest.approx(doc["commands"]["Clockwise"]["rate"])
    assert p.commands[p.names.index("Sharp clockwise")].rate == -0.6  # not in the logs: kept
    assert load_profile(prof).model == pytest.approx((doc["v"], doc["sigma"]))
    assert fig.read_bytes()[:4] == b"\x89PNG"
    # solve accepts the identified profile's model
    out = tmp_path / "f.npz"
    assert main(["solve", str(ROOT / "meshes" / "straight.toml"), "--h", "5",
                 "--n-theta", "8", "--profile", str(prof), "-o", str(out)]) == 0
    assert srhc_pde.Field.load(out).meta["model"]["sigma"] == pytest.approx(doc["sigma"])
    assert "v     =" in capsys.readouterr().out
    assert main(["identify", str(tmp_path / "none.csv"), "-o", str(prof)]) == 2
