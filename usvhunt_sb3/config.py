"""One typed, validated configuration for the hunting world.

Every number of the model lives in :class:`HuntConfig`; its docstring is the parameter
table. The model is docs/environment.md (this project's reading of Xia et al. 2023,
whose copy lost its formulas and tables); where a value was changed, the docstring says why.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import re
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

__all__ = ["HuntConfig", "parse_scenario", "refuse_owned_overrides"]

_SCENARIO = re.compile(r"^(?:usv_hunt-)?(\d+)v(\d+)$")


def parse_scenario(name: str) -> tuple[int, int]:
    """Parse a scenario name such as ``"12v6"`` or ``"usv_hunt-12v6"``.

    :param name: ``NvM`` with N USVs and M evaders, optionally prefixed by ``usv_hunt-``.
    :return: ``(n_usvs, n_evaders)``.
    :raises ValueError: if the name does not match ``NvM``.
    """
    match = _SCENARIO.match(name.strip())
    if not match:
        raise ValueError(f"scenario {name!r} is not of the form 'NvM' (e.g. '12v6' or 'usv_hunt-12v6')")
    return int(match.group(1)), int(match.group(2))


@dataclass
class HuntConfig:
    """Parameters of the USV hunting world (units: m, s, rad).

    ===========================  =========  ==========================================================
    field                        default    meaning
    ===========================  =========  ==========================================================
    ``n_usvs``                   12         N, hunting USVs (>= 1)
    ``n_evaders``                6          M, evaders (>= 1)
    ``usv_v_max``                10.0       USV speed limit (m/s)
    ``usv_a_v_max``              1.0        USV longitudinal acceleration limit (m/s^2)
    ``usv_omega_max``            0.30       USV turn-rate limit (rad/s)
    ``usv_a_omega_max``          0.15       USV turn-acceleration limit (rad/s^2)
    ``evader_v_max``             5.0        evader speed limit at full difficulty (m/s)
    ``evader_a_v_max``           1.0        evader acceleration limit (m/s^2)
    ``evader_omega_max``         0.40       evader turn-rate limit (rad/s)
    ``evader_a_omega_max``       0.20       evader turn-acceleration limit (rad/s^2)
    ``dt``                       1.0        decision period (s)
    ``substeps``                 4          integration sub-steps per decision (semi-implicit Euler)
    ``t_max``                    400.0      episode time limit (s); truncation, not termination
    ``d_cap``                    150.0      hunting (encirclement) radius at full difficulty (m)
    ``alpha_cap``                pi         valid encirclement angle, in (0, 2 pi]
    ``d_comm``                   1200.0     communication range: friends visible (m) [changed, see below]
    ``d_obs``                    400.0      observation radius: evaders visible (m)
    ``d_threat``                 300.0      evader threat-detection radius (m) [changed, see below]
    ``d_collision``              10.0       USV-USV collision distance (m); counted and penalised
    ``k_v``                      1.0        tracking controller: speed gain (1/s)
    ``k_psi``                    1.0        tracking controller: heading gain (1/s^2)
    ``k_omega``                  1.5        tracking controller: turn-rate damping (1/s)
    ``r_cap``, ``k1``            20.0, 1.0  capture reward and its penalty on the std of the ring gaps
    ``r_guide``, ``k2``          0.05, .004 guidance reward and its decay per metre beyond d_cap
    ``r_crash``, ``k3``          1.0, 0.1   collision-risk penalty and its decay per metre
    ``r_time``                   0.02       time penalty per step
    ``reward_weights``           (1,1,1,1)  w1..w4 of capture, guidance, collision, time
    ``shared_reward``            True       every active USV receives the fleet mean (the paper's)
    ``team_spirit``              1.0        with shared_reward: weight of the fleet mean, in [0, 1]; the
                                            rest of a USV's reward is its own R_i (an extension)
    ``spawn_spacing``            100.0      line-abreast spacing of the USVs at start (m)
    ``spawn_margin``             300.0      evader ellipse: half-length beyond the fleet's half width (m)
    ``spawn_depth``              350.0      evader ellipse: half-depth perpendicular to the line (m)
    ``spawn_inner``              0.35       inner/outer radius ratio of the evader spawn annulus
    ``failure_interval``         15.0       one active USV fails every this many seconds ...
    ``max_failures``             0          ... up to this many (0 disables node failure)
    ``failures_uniform``         False      draw each episode's cap from 0..max_failures (a training mix)
    ``difficulty``               1.0        curriculum knob d in [0, 1] (evaluation uses 1)
    ``evader_speed_range``       (0.4, 1.0) evader speed factor at d = 0 and d = 1
    ``d_cap_range``              (2.0, 1.0) d_cap factor at d = 0 and d = 1
    ``evader_strategy``          "apf"      name of a registered evader strategy
    ``evader_memory``            False      add each USV's memory of evaders out of sight [extension, below]
    ``share_sightings``          False      with the memory: friends in d_comm relay what they see [below]
    ``share_captures``           False      with the memory: the news of a capture spreads over the links [below]
    ``memory_speed``             1.0        with the memory: dead-reckon a lost evader at most this many
                                            evader_v_max, in [0, 1] (1: its last seen velocity) [below]
    ===========================  =========  ==========================================================

    Start state: the USVs stand line-abreast, at rest, sharing one random heading; the
    evaders, at rest with random headings, lie at least ``2 * d_cap`` apart in an elliptical
    annulus around the fleet's centre whose long half-axis is ``(N - 1) * spawn_spacing / 2 +
    spawn_margin`` along the line and whose short half-axis is ``spawn_depth``: the radii scale
    with the fleet's width and keep most evaders within ``d_obs`` of some USV at the start.

    Changed defaults (the first design, docs/environment.md section 13, had ``d_comm = 800``
    and ``d_threat = 500``): with those, the scripted heuristic, which uses only what a USV
    observes, captured every evader in only 53 % of 100 12v6 episodes (seeds 0-99). Two
    causes, each fixed by one value:
    evaders sensed USVs (500 m) farther than USVs see evaders (400 m), so they fled from
    hunters that could not see them and were lost; and groups of one or two hunters lost
    contact with free friends beyond 800 m, so no third hunter ever came. With
    ``d_threat = 300`` (< ``d_obs``) and ``d_comm = 1200`` the heuristic succeeds in 82 % of
    the same 100 episodes (``python benchmarks/heuristic_oracle.py --episodes 100``); that was
    the heuristic of the day, today's default scores 0.98 there (docs/benchmarks.md).

    Evader memory (an extension, not the paper's observation): with ``evader_memory`` each USV
    keeps the last sighting (position, velocity, time) of every evader it has seen and observes
    the ones now out of its sight, dead-reckoned with their last seen velocity, as the extra set
    ``evader_memory`` (see ``usvhunt_sb3.envs.usv_hunt``). It uses nothing a USV has not seen itself
    (a tracker that keeps evader identities while they are in view, and its own position); a
    memory is forgotten when its dead-reckoned spot comes within 0.9 d_obs of the USV without the
    evader in view, or when I watch its capture (it is within d_obs then); an evader captured out of
    my view stays remembered, moving on, until I pass its spot: I cannot see a capture I do not
    watch; the age feature lets a policy discount it.
    Why: the trained policies lost evaders that left their view (docs/results.md, section 15),
    while the heuristic, which dead-reckons the same memory, drops from 0.95 to 0.60 success when
    its memory is cut to 60 s (section 13). With it, the tuned recipe's success at 12v6 rose from
    0.49 to 0.78 after the warm start (same seed); the shipped policy observes it. ``memory_speed`` < 1
    dead-reckons a lost evader no faster than ``memory_speed * evader_v_max`` (0.5: the drift of an
    evader with no threat in range); the heuristic's own memory gains from it (``lost_speed``), the
    shipped policy, trained at 1, does not (docs/results.md, section 41).

    Shared sightings (a further extension, off by default): with ``share_sightings`` (which needs
    ``evader_memory``) a USV's memory also takes, at every step, the sightings of the active friends
    within ``d_comm`` (one hop, the same links as the ``friends`` set): an evader that a friend sees
    now enters my memory set at its true position and velocity, with age 0, and dead-reckons from
    there once nobody in my range sees it. Why: with 6 of 12 USVs failing the hunt loses the
    evaders that leave the 400 m view (docs/results.md, section 34), and USVs that can talk over
    1,200 m could tell each other what they see.

    Shared captures (an extension, off by default; needs ``evader_memory``): with
    ``share_captures`` the news of a capture spreads over the radio links: at the step of the
    capture the active USVs that had the evader within ``d_obs`` see it vanish, and at every later
    step every active USV within ``d_comm`` of one that knows learns it (one hop per step); a USV
    that knows forgets that evader. Without it a USV that did not watch a capture keeps chasing the
    dead-reckoned spot of the captured evader (the memory's rule above). Why: a broken fleet spends
    its few free USVs on those ghosts; the news alone raised the shipped policy's success with 6 of
    12 USVs failing from 0.41 to 0.45 (500 episodes), but cost it 0.18 at 24v12, where it was not
    trained with the news (docs/results.md, section 38). Much less than ``share_sightings``: one bit
    per evader, no positions. With ``share_sightings`` as well (the "radio world") the shipped
    policy, unchanged, gains at every fleet size played: 0.35 -> 0.59 with 6 of 12 failing (500
    episodes), 15 s sooner on whole 12v6 fleets (section 39).

    :raises ValueError: on any value out of range, naming the field and the allowed range.
    """

    n_usvs: int = 12
    n_evaders: int = 6
    usv_v_max: float = 10.0
    usv_a_v_max: float = 1.0
    usv_omega_max: float = 0.30
    usv_a_omega_max: float = 0.15
    evader_v_max: float = 5.0
    evader_a_v_max: float = 1.0
    evader_omega_max: float = 0.40
    evader_a_omega_max: float = 0.20
    dt: float = 1.0
    substeps: int = 4
    t_max: float = 400.0
    d_cap: float = 150.0
    alpha_cap: float = math.pi
    d_comm: float = 1200.0
    d_obs: float = 400.0
    d_threat: float = 300.0
    d_collision: float = 10.0
    k_v: float = 1.0
    k_psi: float = 1.0
    k_omega: float = 1.5
    r_cap: float = 20.0
    k1: float = 1.0
    r_guide: float = 0.05
    k2: float = 0.004
    r_crash: float = 1.0
    k3: float = 0.1
    r_time: float = 0.02
    reward_weights: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    shared_reward: bool = True
    team_spirit: float = 1.0
    spawn_spacing: float = 100.0
    spawn_margin: float = 300.0
    spawn_depth: float = 350.0
    spawn_inner: float = 0.35
    failure_interval: float = 15.0
    max_failures: int = 0
    failures_uniform: bool = False
    difficulty: float = 1.0
    evader_speed_range: tuple[float, float] = (0.4, 1.0)
    d_cap_range: tuple[float, float] = (2.0, 1.0)
    evader_strategy: str = "apf"
    evader_memory: bool = False
    share_sightings: bool = False
    share_captures: bool = False
    memory_speed: float = 1.0
    _extra: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            # numpy scalars (a value computed with numpy) as Python's: the config must dump to YAML/JSON.
            if type(value).__module__ == "numpy" and hasattr(value, "item") and getattr(value, "ndim", 1) == 0:
                setattr(self, f.name, value.item())
        for name, what in (
            ("reward_weights", "a list of 4 numbers (w1..w4)"),
            ("evader_speed_range", "a pair of numbers (value at d=0, value at d=1)"),
            ("d_cap_range", "a pair of numbers (value at d=0, value at d=1)"),
        ):
            value = getattr(self, name)
            try:
                items = [] if isinstance(value, str) else list(value)
            except TypeError:
                items = []
            if not items or any(isinstance(w, bool) or not isinstance(w, numbers.Real) for w in items):
                raise ValueError(f"{name} must be {what}, got {value!r}")
            setattr(self, name, tuple(float(w) for w in items))
        self.validate()

    # ------------------------------------------------------------------ validation
    def validate(self) -> None:
        """Check every field; raise :class:`ValueError` naming the first bad one.

        :raises ValueError: if a field is out of its allowed range.
        """
        for name in ("n_usvs", "n_evaders", "substeps"):
            _check_int(name, getattr(self, name), low=1)
        _check_int("max_failures", self.max_failures, low=0)
        if self.max_failures > self.n_usvs:
            raise ValueError(f"max_failures={self.max_failures} must be in [0, n_usvs={self.n_usvs}]")
        positive = (
            "usv_v_max usv_a_v_max usv_omega_max usv_a_omega_max evader_v_max evader_a_v_max "
            "evader_omega_max evader_a_omega_max dt t_max d_cap d_comm d_obs d_threat spawn_spacing "
            "spawn_depth failure_interval k_v k_psi k_omega"
        ).split()
        for name in positive:
            _check_float(name, getattr(self, name), low=0.0, low_open=True)
        # k_omega > 0: without damping the heading loop never settles (see _check_substep).
        for name in ("d_collision", "r_cap", "k1", "r_guide", "k2", "r_crash", "k3", "r_time"):
            _check_float(name, getattr(self, name), low=0.0)
        _check_float("spawn_margin", self.spawn_margin, low=0.0)
        _check_float("spawn_inner", self.spawn_inner, low=0.0, high=1.0, high_open=True)
        _check_float("alpha_cap", self.alpha_cap, low=0.0, high=2 * math.pi, low_open=True)
        _check_float("difficulty", self.difficulty, low=0.0, high=1.0)
        self._check_substep()
        steps = self.failure_interval / self.dt
        if self.max_failures > 0 and abs(steps - round(steps)) > 1e-6:
            # Failures happen between decisions: any other value would be rounded to whole steps.
            raise ValueError(
                f"failure_interval={self.failure_interval} must be a whole number of steps, a multiple of "
                f"dt={self.dt} (e.g. {max(1, round(steps)) * self.dt:g})"
            )
        if len(self.reward_weights) != 4:
            raise ValueError(f"reward_weights must have 4 entries (w1..w4), got {len(self.reward_weights)}")
        for i, w in enumerate(self.reward_weights):
            _check_float(f"reward_weights[{i}]", w)
        for name in ("evader_speed_range", "d_cap_range"):
            value = getattr(self, name)
            if len(value) != 2:
                raise ValueError(f"{name} must be a pair (value at d=0, value at d=1), got {value!r}")
            for i, v in enumerate(value):
                _check_float(f"{name}[{i}]", v, low=0.0, low_open=True)
        for name in ("shared_reward", "evader_memory", "failures_uniform", "share_sightings", "share_captures"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be a bool (true or false), got {getattr(self, name)!r}")
        if self.share_sightings and not self.evader_memory:
            raise ValueError("share_sightings=true needs evader_memory=true (relayed sightings enter the memory set)")
        if self.share_captures and not self.evader_memory:
            raise ValueError("share_captures=true needs evader_memory=true (the news clears the memory set)")
        _check_float("team_spirit", self.team_spirit, low=0.0, high=1.0)
        _check_float("memory_speed", self.memory_speed, low=0.0, high=1.0)
        if self.memory_speed != 1.0 and not self.evader_memory:
            raise ValueError(f"memory_speed={self.memory_speed} needs evader_memory=true (it dead-reckons that memory)")
        if not self.shared_reward and self.team_spirit != 1.0:
            # Two knobs for one thing would leave a reader guessing which wins.
            raise ValueError(
                f"team_spirit={self.team_spirit} needs shared_reward=true (shared_reward=false is team_spirit=0)"
            )
        if self.n_usvs < self.n_required:
            # Legal (unit tests build such worlds), but no episode can succeed: say so.
            warnings.warn(
                f"n_usvs={self.n_usvs} < n_required={self.n_required} (the fewest USVs that encircle an evader "
                f"with alpha_cap={self.alpha_cap:g}): no evader can be captured in this world",
                UserWarning,
                stacklevel=4,  # validate <- __post_init__ <- __init__ <- the caller
            )
        if not isinstance(self.evader_strategy, str) or not self.evader_strategy:
            raise ValueError(f"evader_strategy must be a non-empty strategy name, got {self.evader_strategy!r}")

    def _check_substep(self) -> None:
        """Refuse a sub-step ``h = dt / substeps`` at which the tracking controller does not settle.

        Semi-implicit Euler on the heading loop (error e, turn rate w) has the step matrix
        ``[[1 - h^2 k_psi, -h (1 - h k_omega)], [h k_psi, 1 - h k_omega]]``; its eigenvalues lie in
        the unit circle (Jury) iff ``0 < h k_omega < 2`` and ``h^2 k_psi + 2 h k_omega < 4``. The
        speed loop needs ``h k_v < 2``. Beyond that the boats wobble about a held heading, bounded
        only by the limits. ``integrate`` also wraps headings with one shift, which needs
        ``omega_max h < pi``.

        :raises ValueError: naming dt and substeps and the longest sub-step allowed.
        """
        h = self.dt / self.substeps
        kp, kw, kv = self.k_psi, self.k_omega, self.k_v
        # Longest stable h of each condition (h^2 kp + 2 h kw < 4 solved for h > 0).
        bounds = [2.0 / kv, (-kw + math.sqrt(kw * kw + 4.0 * kp)) * 2.0 / (2.0 * kp)]
        bounds.append(2.0 / kw)  # k_omega > 0 (validate)
        bounds += [math.pi / self.usv_omega_max, math.pi / self.evader_omega_max]
        h_max = min(bounds)
        if h >= h_max:
            raise ValueError(
                f"the integration sub-step dt/substeps = {self.dt:g}/{self.substeps} = {h:g} s is too long: the "
                f"tracking controller (k_v={kv:g}, k_psi={kp:g}, k_omega={kw:g}) oscillates at sub-steps of "
                f"{h_max:.3g} s and more; raise substeps to at least {math.floor(self.dt / h_max) + 1}"
            )

    # ------------------------------------------------------------------ derived values
    @property
    def n_steps(self) -> int:
        """Decisions per episode before truncation."""
        return int(math.ceil(self.t_max / self.dt - 1e-9))

    @property
    def n_required(self) -> int:
        """n_req = floor(2 pi / alpha_cap) + 1: the fewest USVs that can encircle an evader."""
        return int(math.floor(2 * math.pi / self.alpha_cap + 1e-9)) + 1

    def effective_d_cap(self, difficulty: float | None = None) -> float:
        """Encirclement radius at curriculum difficulty ``difficulty`` (default: the config's).

        :param difficulty: d in [0, 1]; ``None`` uses :attr:`difficulty`.
        """
        d = self.difficulty if difficulty is None else difficulty
        lo, hi = self.d_cap_range
        return self.d_cap * (lo + (hi - lo) * d)

    def effective_evader_v_max(self, difficulty: float | None = None) -> float:
        """Evader speed limit at curriculum difficulty ``difficulty`` (default: the config's).

        :param difficulty: d in [0, 1]; ``None`` uses :attr:`difficulty`.
        """
        d = self.difficulty if difficulty is None else difficulty
        lo, hi = self.evader_speed_range
        return self.evader_v_max * (lo + (hi - lo) * d)

    # ------------------------------------------------------------------ construction
    def replace(self, **changes: Any) -> HuntConfig:
        """Return a validated copy with ``changes`` applied.

        :param changes: field names and new values.
        """
        return HuntConfig.from_dict({**self.to_dict(), **changes})

    def to_dict(self) -> dict[str, Any]:
        """Plain-Python dictionary of every field (YAML/JSON friendly)."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if not f.name.startswith("_")}
        for key, value in out.items():
            if isinstance(value, tuple):
                out[key] = list(value)
        return out

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> HuntConfig:
        """Build a config from a mapping, rejecting unknown keys.

        :param values: field names and values.
        :raises ValueError: on an unknown key (the message lists the valid ones) or a bad value.
        """
        known = {f.name for f in dataclasses.fields(cls) if not f.name.startswith("_")}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown HuntConfig field(s) {unknown}; valid fields: {sorted(known)}")
        return cls(**dict(values))

    @classmethod
    def from_scenario(cls, name: str, **overrides: Any) -> HuntConfig:
        """Config for a scenario name like ``"12v6"`` with optional overrides.

        :param name: ``NvM`` (see :func:`parse_scenario`).
        :param overrides: further field values.
        """
        n, m = parse_scenario(name)
        return cls.from_dict({"n_usvs": n, "n_evaders": m, **overrides})

    @property
    def scenario(self) -> str:
        """The scenario name ``"NvM"``."""
        return f"{self.n_usvs}v{self.n_evaders}"


def refuse_owned_overrides(overrides: Mapping[str, Any], owners: Mapping[str, str], label: str = "env_kwargs") -> None:
    """Refuse world overrides that another argument of the caller already sets.

    A ``--env-kwargs n_usvs=24`` beside ``--scenario 12v6`` would otherwise win or lose silently,
    depending on the order in which the caller merges them.

    :param overrides: the world overrides given (``KEY=VALUE`` pairs, parsed).
    :param owners: each reserved key and the argument that sets it, e.g. ``{"max_failures": "--failures"}``.
    :param label: how the caller names the overrides in its error messages.
    :raises ValueError: naming the first reserved key given (alphabetically) and its owner.
    """
    clash = sorted(set(overrides) & set(owners))
    if clash:
        raise ValueError(f"{label} {clash[0]}: set it with {owners[clash[0]]}")


def _check_int(name: str, value: Any, low: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
    if value < low:
        raise ValueError(f"{name}={value} is out of range: must be an integer >= {low}")


def _check_float(
    name: str,
    value: Any,
    low: float = -math.inf,
    high: float = math.inf,
    low_open: bool = False,
    high_open: bool = False,
) -> None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"{name} must be a number, got {value!r}")
    value = float(value)
    lo_ok = value > low if low_open else value >= low
    hi_ok = value < high if high_open else value <= high
    if not (math.isfinite(value) and lo_ok and hi_ok):
        left = "(" if low_open or low == -math.inf else "["  # an infinite bound is never allowed
        right = ")" if high_open or high == math.inf else "]"
        raise ValueError(f"{name}={value!r} is out of range: allowed {left}{low:g}, {high:g}{right}")
