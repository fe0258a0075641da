"""Robot profiles: the paper's Table 1 quantization, gains, and profiles that cannot be used."""

import math
import textwrap

import numpy as np
import pytest

from srhc_pde.core.commands import ProfileError, load_profile


@pytest.mark.parametrize(
    "omega,name",
    [(-1.0, "Sharp clockwise"), (-0.125 - 1e-12, "Sharp clockwise"), (-0.125, "Clockwise"),
     (-0.0625 - 1e-12, "Clockwise"), (-0.0625, "Straight"), (0.0, "Straight"), (0.0625, "Straight"),
     (0.0625 + 1e-12, "Counter-clockwise"), (0.125, "Counter-clockwise"), (0.125 + 1e-12, "Sharp counter-clockwise"),
     (5.0, "Sharp counter-clockwise"), (-math.inf, "Sharp clockwise"), (math.inf, "Sharp counter-clockwise")],
)
def test_table1_quantization_at_every_boundary(profile, omega, name):
    assert profile.names[profile.quantize_one(omega)] == name
    assert profile.names[int(profile.quantize(np.array([omega]))[0])] == name


def test_table1_gains_and_typo_fix(profile):
    gains = {c.name: c.gains for c in profile.commands}
    assert gains == {"Sharp clockwise": (90, 0), "Clockwise": (80, 40), "Straight": (80, 80),
                     "Counter-clockwise": (40, 80), "Sharp counter-clockwise": (0, 90)}
    assert profile.stop_gains == (0, 0)
    assert profile.quantize_one(float("nan")) == -1


def _profile_text(ranges):
    out = ['name = "t"']
    for name, lo, hi, li, hi_inc in ranges:
        out.append(textwrap.dedent(f"""
        [[commands]]
        name = "{name}"
        omega_min = {lo}
        omega_max = {hi}
        min_inclusive = {str(li).lower()}
        max_inclusive = {str(hi_inc).lower()}
        gains = [1, 1]
        rate = 0.0
        speed = 10.0"""))
    return "\n".join(out)


@pytest.mark.parametrize(
    "ranges,needle",
    [
        ([("a", "-inf", 0.0, False, True), ("b", 0.1, "inf", False, False)], "gap in ω between commands 'a'"),
        ([("a", "-inf", 0.2, False, True), ("b", 0.1, "inf", False, False)], "overlap"),
        ([("a", "-inf", 0.0, False, True), ("b", 0.0, "inf", True, False)], "belongs to both"),
        ([("a", "-inf", 0.0, False, False), ("b", 0.0, "inf", False, False)], "belongs to neither"),
        ([("a", -1.0, "inf", True, False)], "not covered"),
        ([("a", "-inf", 1.0, False, True)], "not covered"),
    ],
)
def test_bad_profiles_name_the_command(tmp_path, ranges, needle):
    p = tmp_path / "p.toml"
    p.write_text(_profile_text(ranges))
    with pytest.raises(ProfileError, match=needle):
        load_profile(p)


def test_half_width_round_trips_and_bad_values_are_named(tmp_path):
    from srhc_pde.core.commands import RobotProfile

    prof = load_profile("octoroach")
    assert prof.half_width_mm == 30.0
    (tmp_path / "p.toml").write_text(prof.to_toml())
    again = load_profile(tmp_path / "p.toml")
    assert again == prof and again.half_width_mm == 30.0
    assert RobotProfile.from_description(prof.describe()).half_width_mm == 30.0
    old = prof.describe()
    del old["half_width_mm"]  # a bundle written before profiles carried it
    assert RobotProfile.from_description(old).half_width_mm is None
    for bad in ("-1", "inf", '"wide"', "true"):
        text = prof.to_toml().replace("half_width_mm = 30.0", f"half_width_mm = {bad}")
        (tmp_path / "bad.toml").write_text(text)
        with pytest.raises(ProfileError, match="half_width_mm must be a finite number of mm >= 0"):
            load_profile(tmp_path / "bad.toml")
