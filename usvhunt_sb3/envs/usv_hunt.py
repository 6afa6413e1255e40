"""USV multi-target hunting: a PettingZoo ParallelEnv (Xia et al. 2023, sections 3-4).

N USVs with second-order kinematics hunt M slower evaders that flee by an artificial
potential field on a boundless sea. An evader is captured when the active USVs within
``d_cap`` surround it with every encirclement angle below ``alpha_cap``; it is then
neutralised (stops, leaves every observation and force sum). The episode terminates when
every evader is captured and is truncated at ``t_max``.

Agents: ``usv_0 .. usv_{N-1}``, one shared policy. Each agent observes (Dict, see
``usvhunt_sb3.contract``):

================== ============ ================================================================
key                shape        content (i-centred, world-aligned axes, scaled to about [-1, 1])
================== ============ ================================================================
``friends``        (N-1, 8)     other active USVs within d_comm: d, x, y / d_comm, speed
                                difference / v_max, velocity difference / (2 v_max), Q_ij / pi,
                                Q_ji / pi (bearings seen from i's heading and from j's)
``friends_mask``   (N-1,)       1 for rows in range, 0 for padding
``evaders``        (M, 9)       uncaptured evaders within d_obs: the same eight (scaled by
                                d_obs) plus the demand kappa(m) = tanh((n_req - n_m) / n_req)
``evaders_mask``   (M,)
``encircle``       (2,)         lambda_err: tangent towards the larger neighbouring gap * |alpha_err|/pi
``self``           (4,)         v_x / v_max, v_y / v_max, previous action a_x, a_y
``global_usvs``    (N, 10)      critic only: every USV relative to i: dx, dy / d_comm, v_x, v_y /
                                v_max, active, is_self, its encircle (2) and previous action (2)
``global_usvs_mask`` (N,)
``global_evaders`` (M, 6)       critic only: every evader: dx, dy / d_comm, v_x, v_y / v_max,
                                captured, kappa
``global_evaders_mask`` (M,)
``evader_memory``  (M, 6)       only with ``HuntConfig.evader_memory`` (an extension): evaders seen
                                before and now out of sight, at their last seen spot dead-reckoned
                                with their last seen velocity: d, x, y / d_comm, velocity
                                difference / (2 v_max), seconds since seen / t_max; with
                                ``HuntConfig.share_sightings`` also those seen now only by an
                                active friend within d_comm (age 0); with
                                ``HuntConfig.share_captures`` without the evaders I have heard
                                were captured
``evader_memory_mask`` (M,)
================== ============ ================================================================

Rows are sorted by distance (nearest first); padding rows are zero. A failed USV gets an
all-zero observation and zero reward, stays in the agent list, and ``infos[i]["active"]``
is False.

Actions: ``Box(-1, 1, (2,))``, the expected velocity direction and fraction of v_max;
values outside are clipped, NaN raises ``ValueError``.

Reward (per USV, shared fleet mean by default): capture share, guidance, collision risk,
time; each term is reported in ``infos[agent]["reward_terms"]``.

Parameters: :class:`usvhunt_sb3.config.HuntConfig`.

Version history:

- v0: initial release.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.utils import EzPickle
from pettingzoo import ParallelEnv

from ..config import HuntConfig
from .dynamics import Bodies, Limits, action_to_command, integrate, track
from .evaders import EvaderStrategy, EvaderView, get_evader_strategy, is_batched_strategy
from .geometry import TWO_PI, RingGaps, ring_gaps_from_offsets, wrap_angle, wrap_angle_fast

__all__ = [
    "USVHuntEnv",
    "FRIEND_FEATURES",
    "EVADER_FEATURES",
    "GLOBAL_USV_FEATURES",
    "GLOBAL_EVADER_FEATURES",
    "MEMORY_FEATURES",
    "observed_active",
    "segment_closest_approach",
]

FRIEND_FEATURES = ("d", "x", "y", "dv", "dv_x", "dv_y", "q_ij", "q_ji")
EVADER_FEATURES = (*FRIEND_FEATURES, "kappa")
GLOBAL_USV_FEATURES = ("dx", "dy", "v_x", "v_y", "active", "is_self", "enc_x", "enc_y", "a_x", "a_y")
GLOBAL_EVADER_FEATURES = ("dx", "dy", "v_x", "v_y", "captured", "kappa")
MEMORY_FEATURES = ("d", "x", "y", "dv_x", "dv_y", "age")
#: A remembered spot this close (in d_obs) with the evader out of view is forgotten (I would see it
#: there); the heuristic's ``forget_fraction`` default.
MEMORY_FORGET_FRACTION = 0.9
REWARD_TERMS = ("capture", "guide", "collision", "time")


class USVHuntEnv(ParallelEnv, EzPickle):
    """The hunting world as a PettingZoo ParallelEnv.

    :param config: a :class:`HuntConfig`; ``None`` uses the defaults (12v6).
    :param render_mode: ``None``, ``"rgb_array"`` or ``"human"``.
    :param evader_strategy: optional callable overriding ``config.evader_strategy``; a string
        is taken as that config field (a registered strategy name).
    :param config_overrides: field values applied on top of ``config``.
    """

    metadata = {
        "name": "usv_hunt_v0",
        "render_modes": ["rgb_array", "human"],
        "is_parallelizable": True,
        "render_fps": 10,
    }

    def __init__(
        self,
        config: HuntConfig | None = None,
        render_mode: str | None = None,
        evader_strategy: EvaderStrategy | str | None = None,
        **config_overrides: Any,
    ) -> None:
        EzPickle.__init__(self, config, render_mode, evader_strategy, **config_overrides)
        if config is not None and not isinstance(config, HuntConfig):
            raise TypeError(
                f"config must be a HuntConfig or None, got {type(config).__name__} {config!r}; for a scenario "
                "name use HuntConfig.from_scenario('12v6'), for a dict HuntConfig.from_dict(...)"
            )
        config = config or HuntConfig()
        if isinstance(evader_strategy, str):  # a registered name is the HuntConfig field of that name
            config_overrides["evader_strategy"] = evader_strategy
            evader_strategy = None
        elif evader_strategy is not None and not callable(evader_strategy):
            raise TypeError(f"evader_strategy must be a callable or a registered name, got {evader_strategy!r}")
        if config_overrides:
            config = config.replace(**config_overrides)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode={render_mode!r} is not supported; use one of {self.metadata['render_modes']}"
            )
        self.config = config
        self.render_mode = render_mode
        self._strategy = evader_strategy or get_evader_strategy(config.evader_strategy)
        n, m = config.n_usvs, config.n_evaders
        self.possible_agents = [f"usv_{i}" for i in range(n)]
        self.agents: list[str] = []
        self._usv_limits = Limits(config.usv_v_max, config.usv_a_v_max, config.usv_omega_max, config.usv_a_omega_max)
        self._k_friends = max(n - 1, 1)  # a (0, F) Box breaks downstream stacking
        self._eye = np.eye(n, dtype=np.float32)
        self._not_self = ~np.eye(n, dtype=bool)
        memory_spaces = {}
        if config.evader_memory:
            memory_spaces = {
                "evader_memory": spaces.Box(-1.0, 1.0, (m, len(MEMORY_FEATURES)), np.float32),
                "evader_memory_mask": spaces.Box(0.0, 1.0, (m,), np.float32),
            }
        self._observation_space = spaces.Dict(
            {
                **memory_spaces,
                "friends": spaces.Box(-1.0, 1.0, (self._k_friends, len(FRIEND_FEATURES)), np.float32),
                "friends_mask": spaces.Box(0.0, 1.0, (self._k_friends,), np.float32),
                "evaders": spaces.Box(-1.0, 1.0, (m, len(EVADER_FEATURES)), np.float32),
                "evaders_mask": spaces.Box(0.0, 1.0, (m,), np.float32),
                "encircle": spaces.Box(-1.0, 1.0, (2,), np.float32),
                "self": spaces.Box(-1.0, 1.0, (4,), np.float32),
                "global_usvs": spaces.Box(-np.inf, np.inf, (n, len(GLOBAL_USV_FEATURES)), np.float32),
                "global_usvs_mask": spaces.Box(0.0, 1.0, (n,), np.float32),
                "global_evaders": spaces.Box(-np.inf, np.inf, (m, len(GLOBAL_EVADER_FEATURES)), np.float32),
                "global_evaders_mask": spaces.Box(0.0, 1.0, (m,), np.float32),
            }
        )
        self._action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self._rng = np.random.default_rng()
        self._renderer: Any = None
        self.difficulty = config.difficulty
        self._episode_difficulty = config.difficulty
        self._t = 0
        self.trajectory: list[dict[str, np.ndarray]] = []
        #: ``(observations, batch)`` of the latest reset/step: ``batch[key]`` stacks every agent's
        #: ``observations[agent][key]`` in ``possible_agents`` order (the per-agent arrays are views);
        #: after :meth:`step_batch`, ``(None, batch)``.
        self.last_observation_batch: tuple[dict[str, dict[str, np.ndarray]], dict[str, np.ndarray]] | None = None

    # ------------------------------------------------------------------ spaces
    def observation_space(self, agent: str) -> spaces.Dict:
        """The (shared) observation space of ``agent``.

        :param agent: an agent name.
        """
        return self._observation_space

    def action_space(self, agent: str) -> spaces.Box:
        """The (shared) action space of ``agent``.

        :param agent: an agent name.
        """
        return self._action_space

    # ------------------------------------------------------------------ curriculum
    def set_difficulty(self, difficulty: float) -> None:
        """Set the curriculum difficulty d in [0, 1]; takes effect at the next reset.

        :param difficulty: 0 = slow evaders and a doubled d_cap, 1 = the real task.
        """
        if not 0.0 <= float(difficulty) <= 1.0:
            raise ValueError(f"difficulty={difficulty!r} is out of range: allowed [0, 1]")
        self.difficulty = float(difficulty)

    @property
    def episode_difficulty(self) -> float:
        """The difficulty the current episode runs at (fixed at its reset; :attr:`difficulty` is the
        one the next episode will run at, which :meth:`set_difficulty` changes at once)."""
        return self._episode_difficulty

    @property
    def time(self) -> float:
        """Simulated seconds since the last reset."""
        return self._t * self.config.dt

    # ------------------------------------------------------------------ reset
    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, dict[str, np.ndarray]], dict[str, dict[str, Any]]]:
        """Start an episode.

        :param seed: seeds the episode's random layout and failures.
        :param options: optional ``difficulty`` (float) and exact placement: ``usv_xy``
            (N, 2), ``usv_psi`` (N,), ``usv_v`` (N,), ``evader_xy`` (M, 2), ``evader_psi``
            (M,), ``evader_v`` (M,). Unknown keys raise ``ValueError``.
        :return: ``(observations, infos)``.
        """
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        options = dict(options or {})
        allowed = {"difficulty", "usv_xy", "usv_psi", "usv_v", "evader_xy", "evader_psi", "evader_v"}
        unknown = sorted(set(options) - allowed)
        if unknown:
            raise ValueError(f"unknown reset option(s) {unknown}; allowed: {sorted(allowed)}")
        if "difficulty" in options:
            self.set_difficulty(options.pop("difficulty"))
        cfg = self.config
        n, m = cfg.n_usvs, cfg.n_evaders
        self._episode_difficulty = self.difficulty
        self._d_cap = cfg.effective_d_cap(self.difficulty)
        self._evader_limits = Limits(
            cfg.effective_evader_v_max(self.difficulty),
            cfg.evader_a_v_max,
            cfg.evader_omega_max,
            cfg.evader_a_omega_max,
        )
        self._ev_v_max = self._evader_limits.v_max
        u, e = self._usv_limits, self._evader_limits
        pairs = zip(_limit_tuple(u), _limit_tuple(e), strict=True)
        self._limits = Limits(*(np.concatenate([np.full(n, a), np.full(m, b)]) for a, b in pairs))
        usv, evader = self._spawn()
        usv.xy = _option(options, "usv_xy", usv.xy, (n, 2))
        usv.psi = wrap_angle(_option(options, "usv_psi", usv.psi, (n,)))
        usv.v = np.clip(_option(options, "usv_v", usv.v, (n,)), 0.0, cfg.usv_v_max)
        evader.xy = _option(options, "evader_xy", evader.xy, (m, 2))
        evader.psi = wrap_angle(_option(options, "evader_psi", evader.psi, (m,)))
        evader.v = np.clip(_option(options, "evader_v", evader.v, (m,)), 0.0, self._evader_limits.v_max)
        self.usv, self.evader = usv, evader
        self.usv_active = np.ones(n, dtype=bool)
        self.captured = np.zeros(m, dtype=bool)
        self.capture_time = np.full(m, np.nan)
        self.prev_action = np.zeros((n, 2))
        self._touching = np.zeros((n, n), dtype=bool)
        self._step_closest: np.ndarray | None = None  # (N, N) closest approach of the last step
        # Evader memory (HuntConfig.evader_memory): each USV's last sighting of each evader.
        self._mem_xy = np.zeros((n, m, 2))
        self._mem_vel = np.zeros((n, m, 2))
        self._mem_t = np.zeros((n, m))
        self._mem_ok = np.zeros((n, m), dtype=bool)
        # share_captures: who has heard of which capture, and the step the news has spread to.
        self._news = np.zeros((n, m), dtype=bool)
        self._news_step = 0
        self._failures = 0
        # Drawn after the spawn so that the layouts of a seed do not depend on this option.
        cap = cfg.max_failures
        self._failure_cap = int(self._rng.integers(0, cap + 1)) if cfg.failures_uniform and cap > 0 else cap
        self._t = 0
        self._stats = {"collisions": 0, "reward_sum": 0.0, "active_steps": 0, "term_sums": np.zeros(len(REWARD_TERMS))}
        self.agents = list(self.possible_agents)
        self._update_geometry()
        self.trajectory = [self._snapshot()]
        observations = self._split(self._observations())
        infos = {a: {"active": True} for a in self.agents}
        return observations, infos

    def _spawn(self) -> tuple[Bodies, Bodies]:
        """Line-abreast USVs at rest and evaders in an elliptical annulus, from the seed."""
        cfg, rng = self.config, self._rng
        n, m = cfg.n_usvs, cfg.n_evaders
        heading = rng.uniform(-np.pi, np.pi)
        along = np.array([-np.sin(heading), np.cos(heading)])  # the line is abreast: normal to the heading
        ahead = np.array([np.cos(heading), np.sin(heading)])
        offsets = (np.arange(n) - (n - 1) / 2) * cfg.spawn_spacing
        usv_xy = offsets[:, None] * along[None, :]
        usv = Bodies(usv_xy, np.full(n, heading), np.zeros(n), np.zeros(n))

        half_a = (n - 1) * cfg.spawn_spacing / 2 + cfg.spawn_margin
        half_b = cfg.spawn_depth
        min_sep = 2 * cfg.d_cap
        points: list[np.ndarray] = []
        for _ in range(200 * m):
            if len(points) == m:
                break
            theta = rng.uniform(-np.pi, np.pi)
            scale = np.sqrt(rng.uniform(cfg.spawn_inner**2, 1.0))  # uniform over the annulus area
            p = scale * (half_a * np.cos(theta) * along + half_b * np.sin(theta) * ahead)
            if all(np.hypot(*(p - q)) >= min_sep for q in points):
                points.append(p)
        while len(points) < m:  # crowded: grow outwards along the line so the separation always holds
            k = len(points)
            points.append((half_a + min_sep * (k + 1)) * along * (1 if k % 2 else -1))
        evader_xy = np.array(points)
        evader = Bodies(evader_xy, rng.uniform(-np.pi, np.pi, m), np.zeros(m), np.zeros(m))
        return usv, evader

    # ------------------------------------------------------------------ step
    def step(
        self, actions: dict[str, np.ndarray]
    ) -> tuple[
        dict[str, dict[str, np.ndarray]],
        dict[str, float],
        dict[str, bool],
        dict[str, bool],
        dict[str, dict[str, Any]],
    ]:
        """Advance the world by one decision period ``dt``.

        :param actions: ``{agent: (a_x, a_y)}`` for every agent in :attr:`agents`; actions of
            failed USVs are ignored; values are clipped to [-1, 1].
        :return: ``(observations, rewards, terminations, truncations, infos)``.
        :raises ValueError: on a NaN/inf action or a missing agent.
        """
        if not self.agents:
            raise RuntimeError("step() called on a finished episode; call reset() first")
        batch, rewards_vec, done, truncated, info_list = self._advance(self._check_actions(actions))
        agents = self.possible_agents
        observations = self._split(batch)
        rewards = dict(zip(agents, rewards_vec.tolist(), strict=True))
        terminations = dict.fromkeys(agents, done)
        truncations = dict.fromkeys(agents, truncated)
        infos = dict(zip(agents, info_list, strict=True))
        return observations, rewards, terminations, truncations, infos

    def step_batch(self, actions: np.ndarray) -> tuple[dict[str, np.ndarray], np.ndarray, bool, bool, list[dict]]:
        """:meth:`step` on stacked arrays, for vectorised consumers (``make_vec_env``).

        Same world update as :meth:`step`, without the per-agent dicts. At the end of an episode
        (``terminated or truncated``) the env is finished as after :meth:`step`.

        :param actions: (N, 2) actions in ``possible_agents`` order (failed USVs' rows are ignored).
        :return: ``(observation batch {key: (N, ...)}, rewards (N,), terminated, truncated,
            infos (one dict per agent))``; :attr:`last_observation_batch` is ``(None, batch)``.
        :raises ValueError: on a misshapen or non-finite action.
        """
        return step_worlds([self], [actions])[1][0]

    def _checked_batch(self, actions: np.ndarray) -> np.ndarray:
        """(N, 2) float64 copy of ``actions``, rejecting a finished episode and bad actions."""
        if not self.agents:
            raise RuntimeError("step_batch() called on a finished episode; call reset() first")
        act = np.array(actions, dtype=np.float64)
        n = self.config.n_usvs
        if act.shape != (n, 2):
            raise ValueError(f"step_batch needs actions of shape ({n}, 2), got {act.shape}")
        self._reject_non_finite(act)
        return act

    def _advance(self, act: np.ndarray) -> tuple[dict[str, np.ndarray], np.ndarray, bool, bool, list[dict]]:
        """The world update of one step from validated (N, 2) actions."""
        return _advance_worlds([self], [act])[1][0]

    def _begin(self, act: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Clipped actions (failed USVs' zeroed) and the USVs' expected speeds and headings."""
        act = np.minimum(np.maximum(act, -1.0), 1.0)
        act[~self.usv_active] = 0.0
        v_cmd, psi_cmd = action_to_command(act, self.config.usv_v_max)
        return act, v_cmd, psi_cmd

    def _place(self, act: np.ndarray, bodies: Bodies) -> None:
        """Take the moved bodies (USV rows first) and the applied actions as the new state."""
        n = self.config.n_usvs
        self.usv = Bodies(bodies.xy[:n], bodies.psi[:n], bodies.v[:n], bodies.omega[:n])
        self.evader = Bodies(bodies.xy[n:], bodies.psi[n:], bodies.v[n:], bodies.omega[n:])
        self.prev_action = act
        self._t += 1

    def _capture(self) -> tuple[np.ndarray, RingGaps]:
        """Capture test on the new positions (the geometry is up to date), then neutralise the captured.

        :return: the newly captured evaders and the rings that captured them.
        """
        newly = self._rings.encircled & ~self.captured
        rings_at_capture = self._rings
        if newly.any():
            self.captured |= newly
            self.capture_time[newly] = self._t * self.config.dt
            self.evader.v[newly] = 0.0
            self.evader.omega[newly] = 0.0
            self._update_geometry()
        return newly, rings_at_capture

    def _conclude(
        self, newly: np.ndarray, rewards_vec: np.ndarray, terms: dict[str, Any]
    ) -> tuple[np.ndarray, bool, bool, list[dict]]:
        """The step after the captures and rewards, but the observation: collisions, failures, infos."""
        cfg = self.config
        collisions = self._count_collisions()

        # Node failure happens after the step so that its effect shows in the next observation;
        # infos report who was active during this step (whose reward is real).
        active_this_step = self.usv_active.copy()
        # No failure once the episode is over (the last evader caught, or t_max reached): it would
        # be counted but could change nothing.
        if self._failures < self._failure_cap and not self.captured.all() and self._t < cfg.n_steps:
            period = max(1, int(round(cfg.failure_interval / cfg.dt)))
            if self._t % period == 0 and self.usv_active.any():
                victim = self._rng.choice(np.flatnonzero(self.usv_active))
                self.usv_active[victim] = False
                self._failures += 1
                self._update_geometry()

        done = bool(self.captured.all())
        truncated = (not done) and self._t >= cfg.n_steps
        self._stats["collisions"] += collisions
        self._stats["reward_sum"] += float(terms["fleet"])
        self._stats["term_sums"] += terms["fleet_terms"]
        self._stats["active_steps"] += 1
        self.trajectory.append(self._snapshot())

        common = {
            "n_captured": int(self.captured.sum()),
            "new_captures": int(newly.sum()),
            "collisions": collisions,
            "fleet_reward": float(terms["fleet"]),
            "difficulty": self._episode_difficulty,
            "TimeLimit.truncated": truncated,
        }
        if done or truncated:
            common.update(self.episode_metrics())
        # Plain Python values, built column-wise (this runs for every agent at every step); the
        # literal's keys are REWARD_TERMS, in order (tested).
        capture, guide, collision, time_term = (terms[k].tolist() for k in REWARD_TERMS)
        was_active = active_this_step.tolist()
        failed_now = (active_this_step & ~self.usv_active).tolist()
        infos: list[dict[str, Any]] = [
            {
                **common,
                "active": a,
                "failed_now": f,
                "reward_terms": {"capture": r1, "guide": r2, "collision": r3, "time": r4},
            }
            for a, f, r1, r2, r3, r4 in zip(was_active, failed_now, capture, guide, collision, time_term, strict=True)
        ]
        if done or truncated:
            self.agents = []
        if self.render_mode == "human":
            self.render()
        return rewards_vec, done, truncated, infos

    def _check_actions(self, actions: dict[str, np.ndarray]) -> np.ndarray:
        """Stack the agents' actions, rejecting missing, unknown, misshapen and non-finite ones."""
        if not isinstance(actions, Mapping):
            raise TypeError(
                f"step() takes a dict {{agent: (a_x, a_y)}}, got {type(actions).__name__}; "
                "for an (N, 2) array of every agent's action use step_batch()"
            )
        if len(actions) > len(self.possible_agents):  # equal sizes and no missing agent: none unknown
            unknown = sorted(set(actions) - set(self.possible_agents))
            raise ValueError(
                f"action for unknown agent(s) {unknown}; the agents are {self.possible_agents[0]!r}.."
                f"{self.possible_agents[-1]!r}"
            )
        try:
            act = np.array([actions[a] for a in self.possible_agents], dtype=np.float64)
        except KeyError as exc:
            raise ValueError(
                f"no action for agent {exc.args[0]!r}; step() needs one for every agent in env.agents"
            ) from None
        except (TypeError, ValueError):
            act = None
        n = self.config.n_usvs
        if act is None or act.shape != (n, 2):
            for agent in self.possible_agents:
                if np.size(actions[agent]) != 2:
                    raise ValueError(f"action for {agent!r} must have shape (2,), got {np.shape(actions[agent])}")
            act = np.array([np.asarray(actions[a], dtype=np.float64).reshape(2) for a in self.possible_agents])
        self._reject_non_finite(act)
        return act

    def _reject_non_finite(self, act: np.ndarray) -> None:
        """Raise naming the first agent whose (N, 2) action row holds a NaN or inf."""
        if not np.isfinite(act).all():
            i = int(np.flatnonzero(~np.isfinite(act).all(axis=1))[0])
            raise ValueError(
                f"action for {self.possible_agents[i]!r} is not finite: {act[i].tolist()} "
                "(NaN/inf actions are rejected)"
            )

    def episode_metrics(self) -> dict[str, Any]:
        """Metrics of the episode so far (docs/environment.md section 11).

        :return: ``is_success`` (all captured), ``completion_time`` (s; when not completed, the
            episode's length ``n_steps * dt``: t_max, rounded up to a whole step), ``captures``,
            ``collisions_total``, ``reward_per_step`` (fleet mean),
            ``failures``, ``episode_steps``, and ``reward_terms_per_step``: the fleet mean per step of each
            weighted term (:data:`REWARD_TERMS`; they sum to ``reward_per_step``), which says where a
            policy's reward per step comes from.
        """
        success = bool(self.captured.all())
        steps = max(self._stats["active_steps"], 1)
        return {
            "is_success": success,
            # A failure counts the whole episode: n_steps * dt, which is t_max unless dt does not
            # divide it (then the last step ends after t_max, and a success there would be later).
            "completion_time": float((self._t if success else self.config.n_steps) * self.config.dt),
            "captures": int(self.captured.sum()),
            "collisions_total": int(self._stats["collisions"]),
            "reward_per_step": float(self._stats["reward_sum"] / steps),
            "reward_terms_per_step": dict(zip(REWARD_TERMS, (self._stats["term_sums"] / steps).tolist(), strict=True)),
            "failures": int(self._failures),
            "episode_steps": int(self._t),
        }

    # ------------------------------------------------------------------ world geometry
    def _update_geometry(self) -> None:
        """Distances, rings and demand of the current positions (shared by obs and reward)."""
        _update_geometry_of([self])

    def _count_collisions(self) -> int:
        """New USV-USV contacts this step: active pairs that came within d_collision at any time
        during the step (swept over the sub-steps, see :func:`_move`) and were not in contact at
        the end of the previous step."""
        act = self.usv_active
        both = act[:, None] & act[None, :]
        np.fill_diagonal(both, False)
        d_col = self.config.d_collision
        touching = (self._uu_dist < d_col) & both  # in contact at the end of this step
        during = touching if self._step_closest is None else (self._step_closest < d_col) & both
        new = during & ~self._touching
        self._touching = touching
        return int(new.sum()) // 2  # symmetric, zero diagonal: each pair counted twice

    # ------------------------------------------------------------------ reward
    # ------------------------------------------------------------------ observation
    def _observations(self) -> dict[str, np.ndarray]:
        """The observation batch ``{key: (N, ...)}`` of the current state."""
        return {key: value[0] for key, value in _observe([self]).items()}

    def _split(self, batch: dict[str, np.ndarray]) -> dict[str, dict[str, np.ndarray]]:
        """Per-agent views of the observation batch (PettingZoo's dict of dicts)."""
        per_agent = {agent: {k: v[i] for k, v in batch.items()} for i, agent in enumerate(self.possible_agents)}
        # The stacked batch, for vectorised consumers (make_vec_env) that would re-stack per agent.
        self.last_observation_batch = (per_agent, batch)
        return per_agent

    def state(self) -> np.ndarray:
        """World state as a flat vector (PettingZoo API): per USV x, y, psi, v, omega, active;
        per evader x, y, psi, v, omega, captured."""
        u = np.stack([*self.usv.xy.T, self.usv.psi, self.usv.v, self.usv.omega, self.usv_active], axis=1)
        e = np.stack([*self.evader.xy.T, self.evader.psi, self.evader.v, self.evader.omega, self.captured], axis=1)
        return np.concatenate([u.ravel(), e.ravel()]).astype(np.float32)

    # ------------------------------------------------------------------ rendering
    def _snapshot(self) -> dict[str, np.ndarray]:
        return {
            "usv_xy": self.usv.xy.copy(),
            "usv_psi": self.usv.psi.copy(),
            "usv_active": self.usv_active.copy(),
            "evader_xy": self.evader.xy.copy(),
            "evader_psi": self.evader.psi.copy(),
            "captured": self.captured.copy(),
            "t": np.array(self._t * self.config.dt),
            "d_cap": np.array(self._d_cap),
        }

    def render(self) -> np.ndarray | None:
        """Draw the current frame (``rgb_array``: returns an RGB array; ``human``: shows it)."""
        if self.render_mode is None:
            return None
        from .rendering import Renderer

        if self._renderer is None:
            self._renderer = Renderer(self.config, self.render_mode)
        return self._renderer.render(self.trajectory)

    def close(self) -> None:
        """Release the renderer."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


StepResult = tuple[dict[str, np.ndarray], np.ndarray, bool, bool, list[dict]]


def step_worlds(
    envs: Sequence[USVHuntEnv], actions: Sequence[np.ndarray]
) -> tuple[dict[str, np.ndarray], list[StepResult]]:
    """:meth:`USVHuntEnv.step_batch` of several worlds at once, their physics in one batch.

    The step is numpy call overhead on arrays of a few dozen bodies, so the worlds of a VecEnv share
    the calls: the sub-step loop (evader strategy, tracking controller, integrator) moves them as
    one ``(W, N + M)`` batch and the observations are built as ``(W, N, ...)`` arrays; captures,
    rewards, failures and infos stay per world. The result is bit for bit that of stepping the
    worlds one by one (numpy's elementwise functions and last-axis sums do not depend on the
    leading axes). Worlds whose configurations differ, or whose evader strategy does not take
    batched views (:func:`register_evader_strategy`), are moved in groups or one by one.

    Every world's actions are checked before any world moves.

    :param envs: worlds of one size (``n_usvs``, ``n_evaders``) with an episode in progress.
    :param actions: one (N, 2) action array per world, in ``possible_agents`` order.
    :return: ``(stacked, results)``: the observation batches stacked as ``{key: (W, N, ...)}`` and one
        ``step_batch`` result per world (its batch holds views of ``stacked``).
    :raises ValueError: on a misshapen or non-finite action, ``len(actions) != len(envs)`` or worlds of
        different sizes.
    """
    if len(actions) != len(envs):
        raise ValueError(f"step_worlds needs one action array per world: {len(envs)} worlds, {len(actions)} arrays")
    if len({id(env) for env in envs}) != len(envs):
        raise ValueError("step_worlds got the same world twice")
    sizes = {(env.config.n_usvs, env.config.n_evaders) for env in envs}
    if len(sizes) > 1:
        raise ValueError(f"step_worlds needs worlds of one size (n_usvs, n_evaders), got {sorted(sizes)}")
    checked = [env._checked_batch(a) for env, a in zip(envs, actions, strict=True)]
    stacked, results = _advance_worlds(envs, checked)
    for env, result in zip(envs, results, strict=True):
        env.last_observation_batch = (None, result[0])
    return stacked, results


def _advance_worlds(
    envs: Sequence[USVHuntEnv], acts: Sequence[np.ndarray]
) -> tuple[dict[str, np.ndarray], list[StepResult]]:
    """The world update of one step of each env from validated (N, 2) actions (see :func:`step_worlds`)."""
    begun = [env._begin(a) for env, a in zip(envs, acts, strict=True)]
    groups: list[list[int]] = []  # worlds that share the numpy calls (one configuration, a batched strategy)
    for w, env in enumerate(envs):
        group = next((g for g in groups if _batchable(envs[g[0]], env)), None)
        if group is None:
            groups.append([w])
        else:
            group.append(w)
    ends: list[tuple[np.ndarray, bool, bool, list[dict]]] = [None] * len(envs)  # type: ignore[list-item]
    for members in groups:
        group = [envs[w] for w in members]
        moved_bodies, closest = _move(group, [begun[w] for w in members])
        for k, (env, w, moved) in enumerate(zip(group, members, moved_bodies, strict=True)):
            env._place(begun[w][0], moved)
            env._step_closest = None if closest is None else closest[k]
        _update_geometry_of(group)
        captures = [env._capture() for env in group]
        newly = [c[0] for c in captures]
        rewards = _rewards_of(group, newly, [c[1] for c in captures])
        for w, env, new, (rewards_vec, terms) in zip(members, group, newly, rewards, strict=True):
            ends[w] = env._conclude(new, rewards_vec, terms)
    if len(groups) == 1:
        stacked = _observe(envs)
    else:
        parts = [(members, _observe([envs[w] for w in members])) for members in groups]
        order = np.argsort(np.concatenate([members for members, _ in parts]), kind="stable")
        stacked = {key: np.concatenate([obs[key] for _, obs in parts])[order] for key in parts[0][1]}
    return stacked, [({key: value[w] for key, value in stacked.items()}, *end) for w, end in enumerate(ends)]


def _batchable(a: USVHuntEnv, b: USVHuntEnv) -> bool:
    """Whether two worlds can move in one physics batch (same sizes, gains, limits and strategy)."""
    return a.config == b.config and a._strategy is b._strategy and is_batched_strategy(a._strategy)


def _move(
    envs: Sequence[USVHuntEnv], begun: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]]
) -> tuple[list[Bodies], np.ndarray | None]:
    """Integrate the sub-steps of one decision step for compatible worlds, stacked as (W, N + M).

    :return: the moved bodies of each world, and the (W, N, N) closest USV-USV approach over the
        step (:func:`segment_closest_approach` of every sub-step), or ``None`` when no pair of any
        world started the step near enough to come within ``d_collision`` (the usual case).
    """
    cfg = envs[0].config
    n = cfg.n_usvs
    bodies = Bodies(
        _stack([np.concatenate([e.usv.xy, e.evader.xy]) for e in envs]),
        _stack([np.concatenate([e.usv.psi, e.evader.psi]) for e in envs]),
        _stack([np.concatenate([e.usv.v, e.evader.v]) for e in envs]),
        _stack([np.concatenate([e.usv.omega, e.evader.omega]) for e in envs]),
    )
    v_cmd = np.empty(bodies.v.shape)
    psi_cmd = np.empty(bodies.v.shape)
    v_cmd[:, :n] = _stack([b[1] for b in begun])
    psi_cmd[:, :n] = _stack([b[2] for b in begun])
    same_limits = all(e._ev_v_max == envs[0]._ev_v_max for e in envs)
    if same_limits:  # the usual case: one curriculum level for every world, the (K,) limits broadcast
        limits, ev_v_max = envs[0]._limits, envs[0]._ev_v_max
    else:
        limits = Limits(*(_stack([getattr(e._limits, f) for e in envs]) for f in _LIMIT_FIELDS))
        ev_v_max = np.array([[e._ev_v_max] for e in envs])
    active_usv = _stack([e.usv_active for e in envs])
    active_ev = ~_stack([e.captured for e in envs])
    dead = ~active_usv
    any_dead, any_frozen = bool(dead.any()), not bool(active_ev.all())
    frozen = ~active_ev
    strategy = envs[0]._strategy
    batched = is_batched_strategy(strategy)
    h = cfg.dt / cfg.substeps
    # A contact between decision points would be missed by the end-of-step distances (two USVs
    # closing at 2 v_max cross the 10 m zone in well under dt), so the pairs that start the step
    # within reach are swept sub-step by sub-step. Speeds never exceed v_max, so no pair farther
    # apart than d_collision + 2 v_max dt can touch during the step; those few pairs are gathered.
    reach = cfg.d_collision + 2.0 * cfg.usv_v_max * cfg.dt
    near = np.triu(_stack([e._uu_dist for e in envs]) < reach, k=1)
    pairs = np.nonzero(near) if near.any() else None  # (world, i, j) index arrays, i < j
    if pairs is not None:
        pw, pi, pj = pairs
        closest_pairs = np.full(pw.shape, np.inf)
        rel = bodies.xy[pw, pj] - bodies.xy[pw, pi]
    for _ in range(cfg.substeps):
        if batched:
            view = EvaderView(
                bodies.xy[:, n:], bodies.psi[:, n:], active_ev, bodies.xy[:, :n], active_usv, ev_v_max, cfg.d_threat
            )
            v_cmd[:, n:], psi_cmd[:, n:] = strategy(view)
        else:  # a strategy written for one world at a time (envs holds one world then)
            view = EvaderView(
                bodies.xy[0, n:], bodies.psi[0, n:], active_ev[0], bodies.xy[0, :n], active_usv[0], ev_v_max,
                cfg.d_threat,
            )  # fmt: skip
            v_cmd[0, n:], psi_cmd[0, n:] = strategy(view)
        a_v, a_om = track(bodies, v_cmd, psi_cmd, limits, cfg.k_v, cfg.k_psi, cfg.k_omega)
        if any_dead:  # failed USVs have no thrust nor rudder: they coast to rest and stop turning
            a_v[:, :n][dead] = -cfg.usv_a_v_max
            a_om[:, :n][dead] = np.clip(-bodies.omega[:, :n][dead] / h, -cfg.usv_a_omega_max, cfg.usv_a_omega_max)
        if any_frozen:  # captured evaders are neutralised
            a_v[:, n:][frozen] = 0.0
            a_om[:, n:][frozen] = 0.0
        integrate(bodies, a_v, a_om, limits, h)
        if pairs is not None:
            rel_end = bodies.xy[pw, pj] - bodies.xy[pw, pi]
            np.minimum(closest_pairs, segment_closest_approach(rel, rel_end), out=closest_pairs)
            rel = rel_end
    moved = [Bodies(bodies.xy[w], bodies.psi[w], bodies.v[w], bodies.omega[w]) for w in range(len(envs))]
    if pairs is None:
        return moved, None
    closest = np.full((len(envs), n, n), np.inf)
    closest[pw, pi, pj] = closest[pw, pj, pi] = closest_pairs
    return moved, closest


def observed_active(obs: Mapping[str, np.ndarray], batch_ndim: int = 1) -> np.ndarray:
    """Which rows of an observation batch belong to an active USV, from the observation alone.

    A failed USV observes all zeros, every key included (docs/environment.md section 9); an active
    one always has rows in the critic's ``global_usvs`` set, which has no range limit, so its mask
    decides when it is present. Without it (an actor-only batch) a row counts as active when any of
    its values is non-zero, which also takes for failed a lone USV at rest that sees nothing and
    acted 0 (a case without a teacher signal worth learning).

    :param obs: ``{key: (*batch, ...)}`` observation batch (numpy arrays).
    :param batch_ndim: number of leading batch axes (1: ``(S, ...)``; 2: time-major ``(T, S, ...)``).
    :return: boolean array of shape ``batch``.
    """
    if "global_usvs_mask" in obs:
        return np.asarray(obs["global_usvs_mask"]).max(axis=-1) > 0.5
    rows = [(np.asarray(v) != 0).reshape(*np.shape(v)[:batch_ndim], -1).any(axis=-1) for v in obs.values()]
    if not rows:
        raise ValueError("observed_active needs a non-empty observation")
    return np.logical_or.reduce(rows)


def segment_closest_approach(rel_start: np.ndarray, rel_end: np.ndarray) -> np.ndarray:
    """Closest distance of pairs of points that move uniformly in straight lines over an interval.

    :param rel_start: (..., 2) relative positions (one point of each pair minus the other) at the
        start of the interval.
    :param rel_end: (..., 2) relative positions at its end.
    :return: (...) the smallest distance of each pair over the interval.
    """
    drel = rel_end - rel_start
    # the time of closest approach of the relative motion, clipped to the interval (0 at rest:
    # the numerator is 0 there too)
    s = -(rel_start * drel).sum(axis=-1) / np.maximum((drel * drel).sum(axis=-1), 1e-300)
    s = np.clip(s, 0.0, 1.0)
    at = rel_start + s[..., None] * drel
    return np.sqrt((at * at).sum(axis=-1))


_LIMIT_FIELDS = ("v_max", "a_v_max", "omega_max", "a_omega_max")


def _update_geometry_of(envs: Sequence[USVHuntEnv]) -> None:
    """Distances, rings, demand and encirclement feature of worlds of one size, in one set of numpy calls.

    Each world gets views of the stacked results (``_uu_rel`` ``(N, N, 2)``, ``_uu_dist``, ``_ue_rel``
    ``(N, M, 2)``, ``_ue_dist``, ``_rings`` over its M targets, ``_kappa``, ``_encircle``). The rings
    are row-wise in the targets, so the worlds' targets are simply more rows.
    """
    cfg = envs[0].config
    n, m = cfg.n_usvs, cfg.n_evaders
    w_count = len(envs)
    usv_xy, ev_xy = _stack([e.usv.xy for e in envs]), _stack([e.evader.xy for e in envs])
    active, captured = _stack([e.usv_active for e in envs]), _stack([e.captured for e in envs])
    uu_rel = usv_xy[:, None, :, :] - usv_xy[:, :, None, :]  # [w, i, j] = p_j - p_i
    uu_dist = np.hypot(uu_rel[..., 0], uu_rel[..., 1])
    ue_rel = ev_xy[:, None, :, :] - usv_xy[:, :, None, :]  # [w, i, m] = p_m - p_i
    ue_dist = np.hypot(ue_rel[..., 0], ue_rel[..., 1])
    eligible = active[:, None, :] & ~captured[:, :, None]  # (W, M, N)
    offsets = -ue_rel.transpose(0, 2, 1, 3)  # [w, m, j] = p_j - p_m
    d_caps = [e._d_cap for e in envs]
    d_cap = d_caps[0] if all(d == d_caps[0] for d in d_caps) else np.repeat(d_caps, m)[:, None]
    flat = ring_gaps_from_offsets(
        offsets.reshape(w_count * m, n, 2),
        ue_dist.transpose(0, 2, 1).reshape(w_count * m, n),
        d_cap,
        cfg.alpha_cap,
        eligible.reshape(w_count * m, n),
    )
    rings = RingGaps(*(f.reshape(w_count, m, *f.shape[1:]) for f in flat))
    n_req = cfg.n_required
    kappa = np.tanh((n_req - rings.count) / n_req)

    # lambda_err for every USV: zero unless within d_cap of an uncaptured evader (its nearest such).
    dist = np.where(rings.member.transpose(0, 2, 1), ue_dist, np.inf)  # (W, N, M)
    nearest = np.argmin(dist, axis=-1)[..., None]

    def at_nearest(per_target: np.ndarray) -> np.ndarray:  # (W, M, N) -> (W, N): USV i's value at its target
        return np.take_along_axis(per_target.transpose(0, 2, 1), nearest, axis=-1)[..., 0]

    has = np.isfinite(np.take_along_axis(dist, nearest, axis=-1)[..., 0])
    # Gaps are NaN only for non-members, and where ``has`` the nearest is a member.
    alpha_err = np.where(has, (at_nearest(rings.gap_ccw) - at_nearest(rings.gap_cw)) / 2.0, 0.0)
    theta = at_nearest(rings.azimuth)  # azimuth of i around its evader
    scale = alpha_err / np.pi  # zero where not ``has``
    encircle = np.empty((w_count, n, 2))
    np.multiply(-np.sin(theta), scale, out=encircle[..., 0])  # along the ccw tangent
    np.multiply(np.cos(theta), scale, out=encircle[..., 1])

    for w, env in enumerate(envs):
        env._uu_rel, env._uu_dist = uu_rel[w], uu_dist[w]
        env._ue_rel, env._ue_dist = ue_rel[w], ue_dist[w]
        env._rings = RingGaps(*(f[w] for f in rings))
        env._kappa, env._encircle = kappa[w], encircle[w]


def _rewards_of(
    envs: Sequence[USVHuntEnv], newly: Sequence[np.ndarray], rings: Sequence[RingGaps]
) -> list[tuple[np.ndarray, dict[str, Any]]]:
    """Rewards and reward terms of worlds of one configuration, the dense terms in one set of numpy calls.

    :param envs: the worlds, after their captures.
    :param newly: per world, the (M,) evaders captured in this step.
    :param rings: per world, the rings that captured them.
    :return: per world, ``(rewards (N,), terms)``.
    """
    cfg = envs[0].config
    n = cfg.n_usvs
    w_count = len(envs)
    act = _stack([e.usv_active for e in envs])  # (W, N)
    open_ev = ~_stack([e.captured for e in envs])  # (W, M)
    # r1: each member of a newly closed ring gets its share of an even-ring bonus (rare: per world).
    r1 = np.zeros((w_count, n))
    for w, (new, rg) in enumerate(zip(newly, rings, strict=True)):
        if new.any():
            share = np.nan_to_num((rg.gap_ccw + rg.gap_cw) / 2.0) / TWO_PI  # (M, N)
            bonus = cfg.r_cap * np.exp(-cfg.k1 * rg.gap_std)  # (M,)
            r1[w] = ((share * bonus[:, None]) * (rg.member & new[:, None])).sum(axis=0)
    # r2: guidance towards the nearest uncaptured evader.
    d_caps = [e._d_cap for e in envs]
    d_cap = d_caps[0] if all(d == d_caps[0] for d in d_caps) else np.array(d_caps)[:, None]
    d_tar = np.where(open_ev[:, None, :], _stack([e._ue_dist for e in envs]), np.inf).min(axis=-1)  # (W, N)
    any_open = open_ev.any(axis=-1)
    if not any_open.all():  # no target left: the guidance term is full (and inf - d_cap must not meet k2 = 0)
        d_tar[~any_open] = 0.0
    r2 = np.where(d_tar <= d_cap, cfg.r_guide, cfg.r_guide * np.exp(-cfg.k2 * (d_tar - d_cap)))
    # r3: collision risk from the nearest other active USV.
    d_uu = np.where(act[:, None, :] & envs[0]._not_self, _stack([e._uu_dist for e in envs]), np.inf)
    d_min = d_uu.min(axis=-1)
    r3 = np.where(np.isfinite(d_min), -cfg.r_crash * np.exp(-cfg.k3 * np.minimum(d_min, 1e6)), 0.0)
    r4 = np.full((w_count, n), -cfg.r_time)
    wt = cfg.reward_weights
    weighted = np.stack([wt[0] * r1, wt[1] * r2, wt[2] * r3, wt[3] * r4], axis=-1)  # (W, N, 4)
    per_usv = weighted.sum(axis=-1)
    n_active = act.sum(axis=-1)
    sums = per_usv.sum(axis=-1).tolist()
    counts = n_active.tolist()
    # Fleet mean of each weighted term over the active USVs (W, 4): the episode's reward per step by term.
    fleet_terms = (weighted * act[..., None]).sum(axis=1) / np.maximum(n_active, 1)[:, None]
    out = []
    for w in range(w_count):
        n_act = counts[w]
        all_active = n_act == n
        terms: dict[str, Any] = {"capture": r1[w], "guide": r2[w], "collision": r3[w], "time": r4[w]}
        if all_active:
            fleet = sums[w] / n_act
            rewards = _mix(cfg, fleet, per_usv[w])
        else:
            a = act[w]
            fleet = float(per_usv[w][a].sum()) / n_act if n_act else 0.0
            rewards = np.where(a, _mix(cfg, fleet, per_usv[w]), 0.0)
            terms = {k: np.where(a, v, 0.0) for k, v in terms.items()}
        terms["fleet"] = fleet
        terms["fleet_terms"] = fleet_terms[w]
        out.append((rewards, terms))
    return out


def _mix(cfg: HuntConfig, fleet: float, own: np.ndarray) -> np.ndarray:
    """Each USV's reward: ``team_spirit`` s of the fleet mean and 1 - s of its own ``R_i`` (s = 0 unshared).

    With s of 0 or 1 the products by 0 and 1 are exact, so the shared and the own rewards are bit for bit.
    """
    spirit = cfg.team_spirit if cfg.shared_reward else 0.0
    return spirit * fleet + (1.0 - spirit) * own


def _observe(envs: Sequence[USVHuntEnv]) -> dict[str, np.ndarray]:
    """Observation batches ``{key: (W, N, ...)}`` of worlds of one configuration, in one set of numpy calls.

    Features are written into preallocated float32 arrays: the hot path is numpy call overhead,
    not arithmetic, hence one call per feature for all worlds. Axes: ``w`` world, ``i`` observer,
    ``j`` the other USV, ``m`` evader.
    """
    cfg = envs[0].config
    n, m = cfg.n_usvs, cfg.n_evaders
    w_count = len(envs)
    act = _stack([e.usv_active for e in envs])  # (W, N)
    captured = _stack([e.captured for e in envs])  # (W, M)
    uu_rel, uu_dist = _stack([e._uu_rel for e in envs]), _stack([e._uu_dist for e in envs])  # (W, N, N, 2), (W, N, N)
    ue_rel, ue_dist = _stack([e._ue_rel for e in envs]), _stack([e._ue_dist for e in envs])  # (W, N, M, 2), (W, N, M)
    v_u, psi_u = _stack([e.usv.v for e in envs]), _stack([e.usv.psi for e in envs])
    v_e, psi_e = _stack([e.evader.v for e in envs]), _stack([e.evader.psi for e in envs])
    kappa = _stack([e._kappa for e in envs])  # (W, M)
    encircle64 = _stack([e._encircle for e in envs])  # (W, N, 2)
    prev = _stack([e.prev_action for e in envs])  # (W, N, 2)
    vel_u = np.empty((w_count, n, 2))
    np.multiply(v_u, np.cos(psi_u), out=vel_u[..., 0])
    np.multiply(v_u, np.sin(psi_u), out=vel_u[..., 1])
    vel_e = np.empty((w_count, m, 2))
    np.multiply(v_e, np.cos(psi_e), out=vel_e[..., 0])
    np.multiply(v_e, np.sin(psi_e), out=vel_e[..., 1])
    vmax = cfg.usv_v_max
    f32 = np.float32

    # Friends: other active USVs within d_comm, nearest first.
    f_ok = act[:, :, None] & act[:, None, :] & envs[0]._not_self & (uu_dist < cfg.d_comm)
    usvs = (v_u, vel_u, psi_u)
    f_feat = np.empty((w_count, n, n, len(FRIEND_FEATURES)), f32)
    _fill_relative(f_feat, uu_rel, uu_dist, cfg.d_comm, vmax, usvs, usvs)
    k = envs[0]._k_friends
    friends, friends_mask = _gather_sorted(
        f_feat.reshape(w_count * n, n, -1), uu_dist.reshape(w_count * n, n), f_ok.reshape(w_count * n, n), k
    )

    # Evaders: uncaptured evaders within d_obs, nearest first.
    e_ok = act[:, :, None] & ~captured[:, None, :] & (ue_dist < cfg.d_obs)
    e_feat = np.empty((w_count, n, m, len(EVADER_FEATURES)), f32)
    _fill_relative(e_feat, ue_rel, ue_dist, cfg.d_obs, vmax, usvs, (v_e, vel_e, psi_e))
    e_feat[..., 8] = kappa[:, None, :]
    evaders, evaders_mask = _gather_sorted(
        e_feat.reshape(w_count * n, m, -1), ue_dist.reshape(w_count * n, m), e_ok.reshape(w_count * n, m), m
    )

    memory = _remember(envs, e_ok, vel_e, vel_u, f_ok) if cfg.evader_memory else {}

    own = np.empty((w_count, n, 4), f32)
    own[..., :2] = vel_u / vmax
    own[..., 2:] = prev

    # Global state relative to each USV (critic only; no range limit).
    g_usv = np.empty((w_count, n, n, len(GLOBAL_USV_FEATURES)), f32)
    g_usv[..., 0:2] = uu_rel / cfg.d_comm
    g_usv[..., 2:4] = vel_u[:, None, :, :] / vmax
    g_usv[..., 4] = act[:, None, :]
    g_usv[..., 5] = envs[0]._eye
    g_usv[..., 6:8] = encircle64[:, None, :, :]
    g_usv[..., 8:10] = prev[:, None, :, :]
    g_ev = np.empty((w_count, n, m, len(GLOBAL_EVADER_FEATURES)), f32)
    g_ev[..., 0:2] = ue_rel / cfg.d_comm
    g_ev[..., 2:4] = vel_e[:, None, :, :] / vmax
    g_ev[..., 4] = captured[:, None, :]
    g_ev[..., 5] = np.where(captured, 0.0, kappa)[:, None, :]
    encircle = encircle64.astype(f32)
    friends = friends.reshape(w_count, n, k, -1)
    evaders = evaders.reshape(w_count, n, m, -1)
    for arr in (friends, evaders, encircle, own):  # clip in place (np.clip's wrapper is slow)
        np.minimum(np.maximum(arr, -1.0, out=arr), 1.0, out=arr)
    batch = {
        **memory,
        "friends": friends,
        "friends_mask": friends_mask.reshape(w_count, n, k),
        "evaders": evaders,
        "evaders_mask": evaders_mask.reshape(w_count, n, m),
        "encircle": encircle,
        "self": own,
        "global_usvs": g_usv,
        "global_usvs_mask": np.ones((w_count, n, n), f32),
        "global_evaders": g_ev,
        "global_evaders_mask": np.ones((w_count, n, m), f32),
    }
    if not act.all():  # a failed USV sees nothing at all
        for value in batch.values():
            value[~act] = 0.0
    return batch


def _remember(
    envs: Sequence[USVHuntEnv],
    e_ok: np.ndarray,
    vel_e: np.ndarray,
    vel_u: np.ndarray,
    links: np.ndarray,
) -> dict[str, np.ndarray]:
    """Update every USV's evader memory with what it sees now; the ``evader_memory`` set.

    A sighting overwrites the memory of that evader; an evader out of sight stays at its last seen
    spot moved on with its last seen velocity, and is forgotten once that spot is within
    :data:`MEMORY_FORGET_FRACTION` d_obs (I would see it there) or when I watch its capture (within
    d_obs at that step). The update depends only on the
    current time and state, so observing twice at one step gives the same memory.

    :param envs: worlds of one configuration.
    :param e_ok: (W, N, M) which USV sees which evader now.
    :param vel_e: (W, M, 2) evader velocities.
    :param vel_u: (W, N, 2) USV velocities.
    :param links: (W, N, N) who hears whom: the active friends within d_comm (the ``friends`` set). With
        ``HuntConfig.share_sightings`` a sighting of a linked friend counts as mine for the memory; with
        ``HuntConfig.share_captures`` the news of captures travels over them.
    :return: ``{"evader_memory": (W, N, M, 6), "evader_memory_mask": (W, N, M)}``.
    """
    cfg = envs[0].config
    w_count, n, m = e_ok.shape
    feats = np.zeros((w_count, n, m, len(MEMORY_FEATURES)), np.float32)
    dist = np.zeros((w_count, n, m))
    shown = np.zeros((w_count, n, m), dtype=bool)
    for w, env in enumerate(envs):
        t = env._t * cfg.dt
        seen = e_ok[w]
        # Relayed sightings are current, so they are stored exactly like my own.
        known = seen | ((links[w].astype(np.int32) @ seen.astype(np.int32)) > 0) if cfg.share_sightings else seen
        env._mem_xy[known] = np.broadcast_to(env.evader.xy[None], (n, m, 2))[known]
        env._mem_vel[known] = np.broadcast_to(vel_e[w][None], (n, m, 2))[known]
        env._mem_t[known] = t
        age = t - env._mem_t
        vel = env._mem_vel
        if cfg.memory_speed < 1.0:
            # An evader out of everyone's threat radius keeps its heading at half speed: a lost one
            # is dead-reckoned no faster than memory_speed * evader_v_max (a current sighting exactly).
            cap = cfg.memory_speed * env._ev_v_max  # the episode's, not a pending set_difficulty
            norm = np.maximum(np.hypot(vel[..., 0], vel[..., 1]), 1e-9)
            vel = np.where((age > 0)[..., None], vel * np.minimum(1.0, cap / norm)[..., None], vel)
        rel = env._mem_xy + vel * age[..., None] - env.usv.xy[:, None, :]
        d = np.hypot(rel[..., 0], rel[..., 1])
        env._mem_ok |= known
        env._mem_ok &= known | (d > MEMORY_FORGET_FRACTION * cfg.d_obs)
        if cfg.share_captures:
            env._mem_ok &= ~_spread_news(env, links[w])
        else:
            # A capture I watch (the evader within d_obs at that step) I see: it leaves my memory
            # too, not only my view (the same witnesses as the news of share_captures).
            env._mem_ok &= ~((env.capture_time == t)[None, :] & (env._ue_dist < cfg.d_obs))
        shown[w] = env._mem_ok & ~seen & env.usv_active[:, None]
        dist[w] = d
        feats[w, ..., 0] = d / cfg.d_comm
        feats[w, ..., 1:3] = rel / cfg.d_comm
        feats[w, ..., 3:5] = (vel - vel_u[w][:, None, :]) / (2 * cfg.usv_v_max)
        feats[w, ..., 5] = age / cfg.t_max
    mem, mem_mask = _gather_sorted(
        feats.reshape(w_count * n, m, -1), dist.reshape(w_count * n, m), shown.reshape(w_count * n, m), m
    )
    mem = mem.reshape(w_count, n, m, -1)
    np.minimum(np.maximum(mem, -1.0, out=mem), 1.0, out=mem)
    return {"evader_memory": mem, "evader_memory_mask": mem_mask.reshape(w_count, n, m)}


def _spread_news(env: USVHuntEnv, links: np.ndarray) -> np.ndarray:
    """``HuntConfig.share_captures``: who has heard of which capture, brought up to the current step.

    At the step of a capture the active USVs that had the evader within ``d_obs`` saw it vanish; at
    every later step the news goes one hop further over the radio links. Updated once per world step.

    :param env: the world.
    :param links: (N, N) who hears whom now: the active friends within ``d_comm`` (the ``friends`` set).
    :return: (N, M) bool, USV i has heard that evader m is captured.
    """
    cfg = env.config
    act = env.usv_active
    hears = links.astype(np.int32)
    while env._news_step < env._t:
        env._news_step += 1
        env._news |= (hears @ env._news.astype(np.int32)) > 0
        witness = (env.capture_time == env._news_step * cfg.dt)[None, :] & (env._ue_dist < cfg.d_obs)
        env._news |= witness & act[:, None]
    return env._news


def _stack(parts: list[np.ndarray]) -> np.ndarray:
    """Per-world arrays stacked on a new leading axis (a view for one world)."""
    return parts[0][None] if len(parts) == 1 else np.stack(parts)


def _fill_relative(
    out: np.ndarray,
    rel: np.ndarray,
    dist: np.ndarray,
    scale: float,
    vmax: float,
    observer: tuple[np.ndarray, np.ndarray, np.ndarray],
    other: tuple[np.ndarray, np.ndarray, np.ndarray],
) -> None:
    """The eight relative features of a set (friends or evaders) into ``out[..., :8]`` (W, N, K, F).

    :param rel: (W, N, K, 2) positions of the rows relative to the observers; ``dist`` their norms.
    :param observer: the observers' ``(v, velocity, psi)``, (W, N), (W, N, 2), (W, N).
    :param other: the rows' ``(v, velocity, psi)``, (W, K), (W, K, 2), (W, K).
    """
    v_i, vel_i, psi_i = observer
    v_o, vel_o, psi_o = other
    bearing = np.arctan2(rel[..., 1], rel[..., 0])
    out[..., 0] = dist / scale
    out[..., 1:3] = rel / scale
    out[..., 3] = (v_o[:, None, :] - v_i[:, :, None]) / vmax
    out[..., 4:6] = (vel_o[:, None, :, :] - vel_i[:, :, None, :]) / (2 * vmax)
    out[..., 6] = wrap_angle_fast(bearing - psi_i[:, :, None]) / np.pi  # Q_ij: seen from i's heading
    out[..., 7] = wrap_angle_fast(bearing + np.pi - psi_o[:, None, :]) / np.pi  # Q_ji: seen from the row's


def _limit_tuple(limits: Limits) -> tuple[float, float, float, float]:
    return (limits.v_max, limits.a_v_max, limits.omega_max, limits.a_omega_max)


def _gather_sorted(features: np.ndarray, dist: np.ndarray, ok: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Rows that are ``ok``, nearest first, padded with zeros to ``k`` rows per agent."""
    b, width = dist.shape
    order = np.argsort(np.where(ok, dist, np.inf), axis=1, kind="stable")[:, :k]
    rows = np.arange(b)[:, None]
    mask = ok[rows, order]
    gathered = features[rows, order]
    gathered[~mask] = 0.0
    if order.shape[1] == k:
        return gathered, mask.astype(features.dtype)
    out = np.zeros((b, k, features.shape[-1]), features.dtype)
    out[:, : order.shape[1]] = gathered
    full_mask = np.zeros((b, k), features.dtype)
    full_mask[:, : order.shape[1]] = mask
    return out, full_mask


def _option(options: dict[str, Any], key: str, default: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    if key not in options:
        return default
    value = np.asarray(options[key], dtype=np.float64)
    if value.shape != shape:
        raise ValueError(f"reset option {key!r} must have shape {shape}, got {value.shape}")
    if not np.all(np.isfinite(value)):
        raise ValueError(f"reset option {key!r} must be finite")
    return value.copy()
