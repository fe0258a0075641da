"""Robot profiles: the discrete motor-gain commands and the ω → command quantization.

numpy and the standard library only (the robot runtime imports this). A profile is TOML::

    name = "octoroach"
    half_width_mm = 30.0     # optional: the body's room sideways of the tracked point (planning)
    [[commands]]
    name = "Straight"
    omega_min = -0.0625      # rad/s; -inf / inf for open ends
    omega_max = 0.0625
    min_inclusive = true     # whether omega_min itself belongs to this command
    max_inclusive = true
    gains = [80, 80]         # [left, right] motor gains
    rate = 0.0               # angular rate the robot achieves with it, rad/s
    speed = 20.0             # forward speed it achieves, mm/s
    [stop]
    gains = [0, 0]
    [model]                  # optional, written by `srhc-pde identify`
    v = 20.0                 # mm/s
    sigma = 0.25             # rad/√s

The commands' ranges must tile the real line: sorted by ``omega_min``, each range starts where
the previous one ends, and every boundary value belongs to exactly one of the two commands.
Infinite ends always include ±inf (a saturated ω* maps to the extreme commands).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .errors import SrhcError, check_keys, read_toml
from .resources import hint, locate

__all__ = ["ProfileError", "CommandSpec", "RobotProfile", "load_profile", "STOP"]

STOP = "Stop"


class ProfileError(SrhcError):
    """A robot profile that cannot be used."""


@dataclass(frozen=True)
class CommandSpec:
    """One motor command: the ω range it serves and what the robot does with it.

    Attributes
    ----------
    name : str
    omega_min, omega_max : float
        Range of requested ω (rad/s) mapped to this command.
    min_inclusive, max_inclusive : bool
    gains : (int, int)
        ``(left, right)`` motor gains.
    rate : float
        Angular rate the robot achieves, rad/s (counter-clockwise positive).
    speed : float
        Forward speed it achieves, mm/s.
    """

    name: str
    omega_min: float
    omega_max: float
    min_inclusive: bool
    max_inclusive: bool
    gains: tuple
    rate: float
    speed: float


@dataclass(frozen=True)
class RobotProfile:
    """The command table of a robot; ``commands`` sorted by ω range.

    ``model`` is ``(v mm/s, sigma rad/√s)`` when the profile was identified from the robot's logs
    (its ``[model]`` table), else None.
    """

    name: str
    commands: tuple
    stop_gains: tuple = (0, 0)
    notes: str = ""
    source: str = field(default="", compare=False)
    model: tuple | None = None
    #: the rates and speeds were identified from this robot's logs (``srhc-pde identify``); a
    #: profile that does not say so holds assumptions
    identified: bool = False
    #: the room (mm) the robot's body needs sideways of the tracked point: the planner keeps the
    #: tracked point this far from walls and obstacles unless told otherwise (None: not given, 0 mm)
    half_width_mm: float | None = None

    def __post_init__(self):
        where = f"robot profile {self.name!r}" + (f" ({self.source})" if self.source else "")
        cmds = tuple(sorted(self.commands, key=lambda c: c.omega_min))
        if not cmds:
            raise ProfileError(f"{where}: no commands")
        names = [c.name for c in cmds]
        if len(set(names)) != len(names) or STOP in names:
            raise ProfileError(f"{where}: command names must be unique and not {STOP!r}: {names}")
        for c in cmds:
            if not (c.omega_min <= c.omega_max) or math.isnan(c.omega_min) or math.isnan(c.omega_max):
                raise ProfileError(f"{where}: command {c.name!r} has an empty ω range [{c.omega_min}, {c.omega_max}]")
            if c.omega_min == c.omega_max and not (c.min_inclusive and c.max_inclusive):
                raise ProfileError(f"{where}: command {c.name!r} has an empty ω range")
            if not (math.isfinite(c.rate) and math.isfinite(c.speed) and c.speed > 0):
                raise ProfileError(f"{where}: command {c.name!r} needs a finite rate and a speed > 0 mm/s")
            object.__setattr__(c, "gains", _gains(c.gains, f"{where}: command {c.name!r}"))
        if cmds[0].omega_min != -math.inf:
            raise ProfileError(f"{where}: ω below {cmds[0].omega_min} is not covered (command {cmds[0].name!r} "
                               "should start at -inf)")
        if cmds[-1].omega_max != math.inf:
            raise ProfileError(f"{where}: ω above {cmds[-1].omega_max} is not covered (command {cmds[-1].name!r} "
                               "should end at inf)")
        for a, b in zip(cmds, cmds[1:]):
            if a.omega_max < b.omega_min:
                raise ProfileError(f"{where}: gap in ω between commands {a.name!r} (up to {a.omega_max}) and "
                                   f"{b.name!r} (from {b.omega_min})")
            if a.omega_max > b.omega_min:
                raise ProfileError(f"{where}: commands {a.name!r} and {b.name!r} overlap on "
                                   f"[{b.omega_min}, {a.omega_max}]")
            if a.max_inclusive == b.min_inclusive:
                which = "both" if a.max_inclusive else "neither"
                raise ProfileError(f"{where}: ω = {a.omega_max} belongs to {which} of {a.name!r} and {b.name!r}; "
                                   "exactly one must include it")
        object.__setattr__(self, "commands", cmds)
        object.__setattr__(self, "stop_gains", _gains(self.stop_gains, f"{where}: [stop]"))
        if self.model is not None:
            try:
                v, sigma = (float(x) for x in self.model)
            except (TypeError, ValueError):
                raise ProfileError(f"{where}: [model] needs numbers v (mm/s) and sigma (rad/sqrt(s)), "
                                   f"got {self.model!r}") from None
            if not (math.isfinite(v) and v > 0 and math.isfinite(sigma) and sigma > 0):
                raise ProfileError(f"{where}: [model] v and sigma must be finite and > 0, got v = {v}, sigma = {sigma}")
            object.__setattr__(self, "model", (v, sigma))
        if self.half_width_mm is not None:
            try:
                hw = float(self.half_width_mm)
            except (TypeError, ValueError):
                hw = math.nan
            if isinstance(self.half_width_mm, bool) or not (math.isfinite(hw) and hw >= 0):
                raise ProfileError(f"{where}: half_width_mm must be a finite number of mm >= 0, "
                                   f"got {self.half_width_mm!r}")
            object.__setattr__(self, "half_width_mm", hw)

    @property
    def names(self) -> list[str]:
        return [c.name for c in self.commands]

    @property
    def rates(self) -> np.ndarray:
        """Achieved angular rate of each command, rad/s."""
        return np.array([c.rate for c in self.commands])

    @property
    def speeds(self) -> np.ndarray:
        """Achieved speed of each command, mm/s."""
        return np.array([c.speed for c in self.commands])

    @property
    def neutral(self) -> int:
        """Index of the command that serves ω = 0 (the fallback where no ω is defined)."""
        return self.quantize_one(0.0)

    def quantize(self, omega) -> np.ndarray:
        """Command index for each requested ω (rad/s); NaN maps to -1 (Stop)."""
        w = np.asarray(omega, dtype=float)
        idx = np.full(w.shape, -1, dtype=np.int64)
        for i, c in enumerate(self.commands):
            lo = (w >= c.omega_min) if c.min_inclusive or c.omega_min == -math.inf else (w > c.omega_min)
            hi = (w <= c.omega_max) if c.max_inclusive or c.omega_max == math.inf else (w < c.omega_max)
            idx[lo & hi] = i
        return idx

    def quantize_one(self, omega: float) -> int:
        """Scalar :meth:`quantize` without numpy overhead (for the control loop)."""
        if omega != omega:
            return -1
        for i, c in enumerate(self.commands):
            lo = omega >= c.omega_min if c.min_inclusive or c.omega_min == -math.inf else omega > c.omega_min
            hi = omega <= c.omega_max if c.max_inclusive or c.omega_max == math.inf else omega < c.omega_max
            if lo and hi:
                return i
        return -1

    def describe(self) -> dict:
        """JSON-able description (also the bundle's copy of the profile)."""
        d = {"name": self.name, "notes": self.notes, "identified": self.identified, "stop_gains": list(self.stop_gains),
             "commands": [{"name": c.name, "omega_min": c.omega_min, "omega_max": c.omega_max,
                           "min_inclusive": c.min_inclusive, "max_inclusive": c.max_inclusive,
                           "gains": list(c.gains), "rate": c.rate, "speed": c.speed} for c in self.commands]}
        if self.model is not None:
            d["model"] = {"v": self.model[0], "sigma": self.model[1]}
        if self.half_width_mm is not None:
            d["half_width_mm"] = self.half_width_mm
        return d

    def to_toml(self, comments: dict | None = None) -> str:
        """The profile as a TOML file that :func:`load_profile` reads back to an equal profile.

        ``comments`` maps a command name, or ``"model"``, to a comment line written above it.
        """
        comments = comments or {}

        def num(v):
            return "inf" if v == math.inf else "-inf" if v == -math.inf else repr(float(v))

        def note(key):
            return [f"# {comments[key]}"] if key in comments else []

        lines = [] if self.identified else [
            "# ASSUMPTION: the achieved angular rates and speeds below were NOT identified from this robot's",
            "# logs. Replace them with `srhc-pde identify` output from open-loop runs of your robot before",
            "# trusting success probabilities."]
        lines += [f"name = {_toml_str(self.name)}", f"notes = {_toml_str(self.notes)}",
                  f"identified = {str(self.identified).lower()}"]
        if self.half_width_mm is not None:
            lines += [f"half_width_mm = {num(self.half_width_mm)}  # the body's room sideways of the tracked point"]
        lines += ["", "[stop]",
                 f"gains = [{self.stop_gains[0]}, {self.stop_gains[1]}]"]
        if self.model is not None:
            lines += ["", *note("model"), "[model]", f"v = {num(self.model[0])}  # mm/s",
                      f"sigma = {num(self.model[1])}  # rad/sqrt(s)"]
        for c in self.commands:
            lines += ["", *note(c.name), "[[commands]]", f"name = {_toml_str(c.name)}",
                      f"omega_min = {num(c.omega_min)}", f"omega_max = {num(c.omega_max)}",
                      f"min_inclusive = {str(c.min_inclusive).lower()}", f"max_inclusive = {str(c.max_inclusive).lower()}",
                      f"gains = [{c.gains[0]}, {c.gains[1]}]", f"rate = {num(c.rate)}", f"speed = {num(c.speed)}"]
        return "\n".join(lines) + "\n"

    @classmethod
    def from_description(cls, d: dict, source: str = "") -> "RobotProfile":
        """Inverse of :meth:`describe` (also reads the parsed TOML)."""
        where = source or "robot profile"
        try:
            cmds = tuple(
                CommandSpec(str(c["name"]), float(c["omega_min"]), float(c["omega_max"]),
                            bool(c.get("min_inclusive", True)), bool(c.get("max_inclusive", True)),
                            _gains(c["gains"], f"{where}: command {c.get('name')!r}"), float(c["rate"]),
                            float(c["speed"]))
                for c in d["commands"])
        except KeyError as exc:
            raise ProfileError(f"{where}: a command is missing the key {exc}") from None
        except (TypeError, ValueError) as exc:
            raise ProfileError(f"{where}: bad command entry ({exc})") from None
        stop = d.get("stop_gains", d.get("stop", {}).get("gains", (0, 0)))
        m = d.get("model")
        if m is not None:
            if not isinstance(m, dict) or "v" not in m or "sigma" not in m:
                raise ProfileError(f"{where}: [model] needs numbers v (mm/s) and sigma (rad/sqrt(s))")
            m = (m["v"], m["sigma"])
        identified = d.get("identified", False)
        if not isinstance(identified, bool):
            raise ProfileError(f"{where}: identified must be true or false, got {identified!r}")
        return cls(str(d.get("name", "profile")), cmds, tuple(stop), str(d.get("notes", "")), source, m, identified,
                   d.get("half_width_mm"))


def _gains(value, what: str) -> tuple[int, int]:
    """``[left, right]`` motor gains as integers that fit the radio packet's signed 16-bit fields."""
    try:
        left, right = value
        if all(not isinstance(g, bool) and float(g) == int(g) and -32768 <= int(g) <= 32767 for g in (left, right)):
            return int(left), int(right)
    except (TypeError, ValueError, OverflowError):
        pass
    raise ProfileError(f"{what}: gains must be [left, right] integers from -32768 to 32767, got {value!r}")


def load_profile(path) -> RobotProfile:
    """Read a robot profile TOML file (see the module docstring), or a built-in profile by name
    (``"octoroach"``, ``"octoroach_slow"``).

    Raises
    ------
    ProfileError
        Missing or invalid file, missing keys, gaps or overlaps in the ω ranges (naming the commands).
    """
    path = locate(path, "profile")
    data = read_toml(path, "robot profile", ProfileError, hint("profile"))
    check_keys(data, ("name", "notes", "identified", "half_width_mm", "stop", "commands", "model"), str(path), ProfileError)
    check_keys(data.get("stop"), ("gains",), f"{path} [stop]", ProfileError)
    check_keys(data.get("model"), ("v", "sigma"), f"{path} [model]", ProfileError)
    for i, c in enumerate(data.get("commands") or []):
        check_keys(c, ("name", "omega_min", "omega_max", "min_inclusive", "max_inclusive", "gains", "rate", "speed"),
                   f"{path} [[commands]] {i}", ProfileError)
    if "commands" not in data:
        raise ProfileError(f"{path}: no [[commands]] tables")
    return RobotProfile.from_description(data, source=str(path))


def _toml_str(s: str) -> str:
    """A TOML basic string (JSON's escaping is valid TOML)."""
    import json

    return json.dumps(str(s), ensure_ascii=False)
