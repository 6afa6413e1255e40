"""Scripted policies: a yardstick for learned ones and a test oracle for the world.

Both act on the *decentralised* observation only (the keys an actor may read), batched
over agents: ``policy(obs) -> actions`` with ``obs[key]`` of shape ``(B, ...)`` and actions
``(B, 2)`` in [-1, 1].
"""

from __future__ import annotations

from collections.abc import Collection, Mapping, Sequence
from pathlib import Path

import numpy as np

from ..config import HuntConfig
from ..envs.geometry import wrap_angle

__all__ = [
    "RandomPolicy",
    "HeuristicPolicy",
    "parse_heuristic_spec",
    "parse_policy_specs",
    "separation_push",
    "stack_observations",
    "SCRIPTED_POLICIES",
]


def stack_observations(observations: Mapping[str, Mapping[str, np.ndarray]], agents: list[str]) -> dict:
    """Stack per-agent Dict observations into batch-first arrays.

    :param observations: ``{agent: {key: array}}`` as returned by the ParallelEnv.
    :param agents: agent order of the batch.
    :return: ``{key: array of shape (len(agents), ...)}``.
    """
    keys = observations[agents[0]].keys()
    return {k: np.stack([observations[a][k] for a in agents]) for k in keys}


def separation_push(obs: Mapping[str, np.ndarray], config: HuntConfig, separation: float) -> np.ndarray:
    """The push away from friends closer than ``separation``, in units of v_max, from the observation.

    Each friend at distance d < ``separation`` pushes straight away from itself with a strength that
    grows linearly from 0 at ``separation`` to 1 at contact; the pushes add. The heuristic adds it to
    its desired velocity, :func:`usvhunt_sb3.policies.guard.add_separation_guard` to any policy's
    action.

    :param obs: batch-first observation dict with the keys ``friends`` and ``friends_mask``.
    :param config: the world's parameters (``d_comm`` scales the friends' features).
    :param separation: the distance (m) below which friends repel, > 0.
    :return: (B, 2) push vectors in the USVs' own frame (the observation's).
    """
    fr, fr_mask = obs["friends"], obs["friends_mask"] > 0.5
    fr_xy = fr[..., 1:3] * config.d_comm
    fd = np.maximum(fr[..., 0] * config.d_comm, 1e-3)
    push = np.clip((separation - fd) / separation, 0.0, 1.0) * fr_mask
    return -(push[..., None] * fr_xy / fd[..., None]).sum(1)


def _valid_first(ok: np.ndarray, k: int, *arrays: np.ndarray) -> list[np.ndarray]:
    """The first ``k`` slots of each row, valid ones (``ok``) first in their order: ``ok`` and each array.

    :param ok: (B, S) bool validity of each slot.
    :param k: slots kept per row.
    :param arrays: (B, S) or (B, S, F) arrays reordered like ``ok``.
    """
    keep = np.argsort(~ok, axis=1, kind="stable")[:, :k]
    return [np.take_along_axis(a, keep if a.ndim == 2 else keep[..., None], axis=1) for a in (ok, *arrays)]


def _cap_speed(vel: np.ndarray, cap: float) -> np.ndarray:
    """``vel`` (..., 2) with every vector's norm limited to ``cap``."""
    norm = np.maximum(np.hypot(vel[..., 0], vel[..., 1]), 1e-9)
    return vel * np.minimum(1.0, cap / norm)[..., None]


def _absolute_velocity(own_v: np.ndarray, rows: np.ndarray, v_max: float) -> np.ndarray:
    """Velocities (B, K, 2) of observed rows (friends or evaders), decoded from their relative velocity.

    :param own_v: (B, 2) my velocity (m/s).
    :param rows: (B, K, F) set rows whose columns 4:6 hold the velocity relative to me over 2 v_max.
    :param v_max: the USVs' top speed (m/s), the observation's scale.
    """
    return own_v[:, None, :] + rows[..., 4:6] * 2 * v_max


def _nearest(xy: np.ndarray, ok: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The nearest of each row's valid spots ``xy`` (B, S, 2), relative to me: (B, 2), and whether any (B,)."""
    d = np.where(ok, np.hypot(xy[..., 0], xy[..., 1]), np.inf)
    j = np.argmin(d, axis=1)
    rows = np.arange(len(xy))
    return xy[rows, j], np.isfinite(d[rows, j])


class RandomPolicy:
    """Uniform random actions in [-1, 1]^2.

    :param seed: seed of the policy's own generator.
    """

    def __init__(self, seed: int | None = None) -> None:
        self.rng = np.random.default_rng(seed)

    def seed(self, seed: int | Sequence[int] | None) -> None:
        """Restart the generator (``evaluate`` does this at each episode, from its seed).

        :param seed: new seed (as :func:`numpy.random.default_rng` takes it).
        """
        self.rng = np.random.default_rng(seed)

    def __call__(self, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        """Actions for a batch of observations.

        :param obs: batch-first observation dict.
        """
        return self.rng.uniform(-1.0, 1.0, size=(len(obs["self"]), 2)).astype(np.float32)


class HeuristicPolicy:
    """A decentralised hunter that reads only what a USV observes.

    Each USV picks a target among the evaders it sees, by distance and demand kappa
    (staying with an evader it is already within ``d_cap`` of), takes an evenly spaced
    slot on a ring of radius ``ring_fraction * d_cap`` around it (equalising its azimuth
    gaps with the friends hunting the same evader), tracks the slot with a feed-forward of
    the evader's velocity, and keeps clear of friends. With no evader in sight it closes on
    the friends it sees (where they are, the hunt is).

    :param config: the world's parameters (scales of the observation, d_cap, speeds).
    :param ring_fraction: ring radius over d_cap.
    :param demand_weight: metres of distance one unit of kappa is worth.
    :param join_weight: metres of distance each friend already around an evader is worth (a pull
        towards evaders that others hunt already). 0 since 2026-12-18 (was 150): the same success,
        12-14 s sooner at 12v6, 9-14 s at 24v12, 15-28 s at 48v24, no effect with a broken fleet
        (docs/results.md, sections 44 and 45). ``join_weight=150`` gives the heuristic of sections 13-44.
    :param group_radius: friends within this many d_cap of an evader count as its hunters, and I
        stay with an evader this close. 1.5 since 2026-12-14 (was 2.5): on 200 fresh 12v6 seeds
        success 0.825 -> 0.935 and completion 267 -> 223 s (docs/results.md, section 13).
    :param gain: proportional gain (1/s) on the slot position error.
    :param separation: distance (m) below which friends repel, with a push that grows linearly to
        v_max at contact. 250 since 2026-12-15 (was 40): on 600 fresh 12v6 episodes collisions 1.91
        -> 0.06 per episode, success 0.92 -> 0.95, completion -11 s (docs/results.md, section 27).
    :param forget_fraction: a remembered spot closer than this many d_obs is forgotten (I would
        see an evader there).
    :param memory_s: a remembered spot is forgotten after this many seconds.
    :param chase_speed: a distant friend faster than this (m/s) is taken to be on a hunt.
    :param herd_arc: width (rad) of the arc that herding hunters spread over on the far side.
    :param search_outward: a USV with no evader in sight, no memory and no chasing friend in view
        heads away from the friends' centroid (or on along its heading, with no friend in view) at
        this fraction of v_max, instead of gathering at the centroid (0, the default: gather). A
        probe of docs/results.md section 34's finding that broken fleets lose the evaders they
        cannot see; it changed nothing measurable there (idle USVs are rare).
    :param observed_memory: 1: with no evader in sight, also search the spots of the observation's
        ``evader_memory`` set (the world's memory, with ``HuntConfig.share_sightings`` the friends'
        current sightings too), whichever spot is nearest, mine or the observed ones (an observed
        spot's coordinates saturate at +-d_comm; older than ``memory_s``: ignored); 0 (the default):
        my own memory only. Ignored where the observation has no such set. A switch: 0 or 1.
    :param own_memory: 0: with ``observed_memory=1``, search the observed set's spots only, not my own
        memory's (so that ``HuntConfig.share_captures`` news, which removes captured evaders from the
        observed set, is obeyed: my own memory keeps them); 1 (the default): both. A switch: 0 or 1.
    :param lost_speed: an evader out of my sight is dead-reckoned no faster than this many evader_v_max
        (1, the default: at its last seen velocity). 0.5 is the speed of an evader with no USV in its
        threat radius (it keeps its heading at half speed), the usual case out of sight: with 6 of 12
        USVs failing +0.05 [+0.02, +0.09] success over 300 fresh episodes, and with ``pack_memory=1``
        as well +0.07 [+0.04, +0.10] over 500 (0.49 against 0.42; docs/results.md, section 41).
    :param pack_memory: 1: hunters with fewer than n_req around their evader and no other friend in view
        herd it towards where they last saw the others (dead-reckoned), instead of ringing it as a
        pair; 0 (the default): they herd only towards friends in view. A switch: 0 or 1.
    :param rally: remember where friends were when they left my radio range (dead-reckoned at no more
        than ``rally_speed`` evader_v_max, forgotten once that spot is back within 0.9 d_comm) and,
        with no evader in sight, head for the nearest such spot: 1 when I have no memory of an
        evader and no chasing friend in view, 2 before my memories too; 0 (the default): never. A
        probe of the broken fleet's last evader (two hunters on it, the others out of radio range):
        with 6 of 12 USVs failing 1 changed nothing and 2 lost (docs/results.md, section 44).
    :param rally_speed: with ``rally``, the most a remembered friend is dead-reckoned at, in
        evader_v_max (a friend out of range usually hunts an evader that drifts at half speed).
    :param memory_push: a remembered evader spot that comes into my view empty is moved one d_obs on
        along its velocity, up to this many times, instead of being forgotten (0, the default: forgotten
        at once); a probe: with 6 of 12 failing it lost (section 44).
    :param sweep: a USV with no evader in sight, no memory and no chasing friend in view adds a cruise
        of this fraction of v_max along the mean heading of itself and its friends in view (a flock
        that sweeps the sea instead of gathering at rest); 0 (the default): none. A probe: with 6 of
        12 failing it changed nothing (section 44).
    :param failure_spots: 1: remember where friends vanished well inside my radio range (within 0.9
        d_comm: they failed, they cannot have left) and search there as I search my memories, the
        nearest spot first, until I come within 0.9 d_obs of it; 0 (the default): no such spots. A
        switch: 0 or 1. A broken fleet's lost evaders were last seen at about 95 s, while its USVs
        fail (section 44).
    :raises ValueError: on a parameter out of its range, naming it.
    """

    #: Allowed range of each parameter: (low, high, low end open).
    RANGES: dict[str, tuple[float, float, bool]] = {
        "ring_fraction": (0.0, 1.0, True),
        "demand_weight": (0.0, float("inf"), False),
        "join_weight": (0.0, float("inf"), False),
        "group_radius": (0.0, float("inf"), True),
        "gain": (0.0, float("inf"), True),
        "separation": (0.0, float("inf"), True),
        "forget_fraction": (0.0, 1.0, True),
        "memory_s": (0.0, float("inf"), True),
        "chase_speed": (0.0, float("inf"), False),
        "herd_arc": (0.0, 2 * np.pi, False),
        "search_outward": (0.0, 1.0, False),
        "observed_memory": (0.0, 1.0, False),
        "own_memory": (0.0, 1.0, False),
        "lost_speed": (0.0, 1.0, False),
        "pack_memory": (0.0, 1.0, False),
        "rally": (0.0, 2.0, False),
        "rally_speed": (0.0, 1.0, False),
        "memory_push": (0.0, 20.0, False),
        "sweep": (0.0, 1.0, False),
        "failure_spots": (0.0, 1.0, False),
    }

    #: Parameters that are switches: 0 or 1 only.
    SWITCHES: frozenset[str] = frozenset({"observed_memory", "own_memory", "pack_memory", "failure_spots"})

    #: Parameters that take whole numbers only.
    INTEGERS: frozenset[str] = frozenset({"rally", "memory_push"})

    #: Parameters added after the first release, at the value that gives the policy from before
    #: they existed: a record that lacks one (a warm start saved by an older version) read it so.
    NEUTRAL: dict[str, float] = {
        "search_outward": 0.0,
        "observed_memory": 0.0,
        "own_memory": 1.0,
        "lost_speed": 1.0,
        "pack_memory": 0.0,
        "rally": 0.0,
        "rally_speed": 0.5,
        "memory_push": 0.0,
        "sweep": 0.0,
        "failure_spots": 0.0,
    }

    def __init__(
        self,
        config: HuntConfig,
        ring_fraction: float = 0.6,
        demand_weight: float = 100.0,
        join_weight: float = 0.0,
        group_radius: float = 1.5,
        gain: float = 0.08,
        separation: float = 250.0,
        forget_fraction: float = 0.9,
        memory_s: float = float("inf"),
        chase_speed: float = 3.0,
        herd_arc: float = 2.0,
        search_outward: float = 0.0,
        observed_memory: float = 0.0,
        own_memory: float = 1.0,
        lost_speed: float = 1.0,
        pack_memory: float = 0.0,
        rally: float = 0.0,
        rally_speed: float = 0.5,
        memory_push: float = 0.0,
        sweep: float = 0.0,
        failure_spots: float = 0.0,
    ) -> None:
        values = dict(locals())
        self.params: dict[str, float] = self.check_params({name: values[name] for name in self.RANGES})
        self.config = config
        self.ring = ring_fraction * config.d_cap
        self.demand_weight = demand_weight
        self.join_weight = join_weight
        self.group_radius = group_radius
        self.gain = gain
        self.separation = separation
        self.forget_fraction = forget_fraction
        self.memory_s = memory_s
        self.chase_speed = chase_speed
        self.herd_arc = herd_arc
        self.search_outward = search_outward
        self.observed_memory = float(observed_memory)
        self.own_memory = float(own_memory)
        self.lost_speed = lost_speed
        self.pack_memory = float(pack_memory)
        self.rally = float(rally)
        self.rally_speed = rally_speed
        self.memory_push = float(memory_push)
        self.sweep = sweep
        self.failure_spots = float(failure_spots)
        self._fail: tuple[np.ndarray, np.ndarray] | None = None
        self._mpush: np.ndarray | None = None
        self._pack: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._fmem: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._mem: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None

    @classmethod
    def complete_params(cls, params: Mapping[str, float]) -> dict[str, float]:
        """Fill the parameters a record lacks with their :attr:`NEUTRAL` values.

        :param params: recorded parameters, e.g. the ``teacher_params`` of a saved warm start.
        :return: a copy with every :attr:`NEUTRAL` parameter it lacked added.
        """
        return {**cls.NEUTRAL, **params}

    @classmethod
    def check_params(cls, params: Mapping[str, float]) -> dict[str, float]:
        """Check heuristic parameters (a subset is fine) against :attr:`RANGES`.

        :param params: parameter names and values, e.g. ``{"group_radius": 2.5}``.
        :return: the same as floats.
        :raises ValueError: on an unknown name (listing the valid ones) or a value out of its range,
            naming the parameter and the range.
        """
        unknown = sorted(set(params) - set(cls.RANGES))
        if unknown:
            raise ValueError(f"unknown key(s) {unknown}; valid keys: {list(cls.RANGES)}")
        for name, value in params.items():
            low, high, low_open = cls.RANGES[name]
            v = float(value)
            high_closed = np.isfinite(high) or name == "memory_s"  # memory_s=inf: never forget
            ok = (v > low if low_open else v >= low) and (v <= high if high_closed else v < high)
            if not ok:  # NaN fails both comparisons
                left, right = "(" if low_open else "[", "]" if high_closed else ")"
                raise ValueError(
                    f"HeuristicPolicy {name}={v!r} is out of range: allowed {left}{low:g}, {high:g}{right}"
                )
            if name in cls.SWITCHES and v not in (0.0, 1.0):
                raise ValueError(f"HeuristicPolicy {name}={v!r} is a switch: allowed 0 or 1")
            if name in cls.INTEGERS and v != int(v):
                raise ValueError(f"HeuristicPolicy {name}={v!r} must be a whole number in [{low:g}, {high:g}]")
        if float(params.get("own_memory", 1.0)) == 0.0 and float(params.get("observed_memory", 0.0)) == 0.0:
            # Without the observed set the heuristic would have no memory at all, silently.
            raise ValueError("HeuristicPolicy own_memory=0 needs observed_memory=1 (the memory it searches instead)")
        return {name: float(value) for name, value in params.items()}

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Forget the remembered evader positions (all, or the rows where ``mask`` is True).

        :param mask: optional (B,) bool of rows whose episode starts.
        """
        if mask is None or self._mem is None:
            self._mem = self._pack = self._fmem = self._mpush = self._fail = None
            return
        if self._fmem is not None:
            self._fmem[1][np.asarray(mask, dtype=bool)] = False
        if self._fail is not None:
            self._fail[1][np.asarray(mask, dtype=bool)] = False
        self._mem[1][np.asarray(mask, dtype=bool)] = False
        if self._pack is not None:
            self._pack[2][np.asarray(mask, dtype=bool)] = False

    def _memory(self, b: int, m: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        if self._mem is None or self._mem[0].shape[:2] != (b, m):
            self._mem = (np.zeros((b, m, 2)), np.zeros((b, m), dtype=bool), np.zeros((b, m)), np.zeros((b, m, 2)))
        return self._mem

    def _pack_centroid(
        self, fr: np.ndarray, others: np.ndarray, far_c: np.ndarray, own_v: np.ndarray, has_tgt: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """``pack_memory``: the others' centroid, or where I last saw it (dead-reckoned) if none is in view.

        :return: the centroid to herd towards (B, 2) and whether there is one (B,).
        """
        b, vmax = len(fr), self.config.usv_v_max
        if self._pack is None or self._pack[0].shape[0] != b:
            self._pack = (np.zeros((b, 2)), np.zeros((b, 2)), np.zeros(b, dtype=bool))
        p_xy, p_vel, p_ok = self._pack
        p_xy += (p_vel - own_v) * self.config.dt  # in my frame, which moves with me
        seen = others.any(axis=1)
        count = np.maximum(others.sum(1), 1)[:, None]
        o_vel = own_v + np.where(others[..., None], fr[..., 4:6] * 2 * vmax, 0.0).sum(1) / count
        p_xy[seen], p_vel[seen] = far_c[seen], o_vel[seen]
        p_ok |= seen
        # Hunters with too few friends in view drive their evader towards where they last saw the
        # others: a pair alone can never close a ring, and is otherwise found only by chance.
        use = p_ok & ~seen & has_tgt
        return np.where(use[:, None], p_xy, far_c), seen | use

    def _friend_memory(self, fr: np.ndarray, fr_mask: np.ndarray, own_v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``rally``: where I last saw friends that have left my radio range (dead-reckoned).

        :return: the nearest such spot (B, 2) and whether there is one (B,).
        """
        cfg, vmax = self.config, self.config.usv_v_max
        b, k = fr_mask.shape
        if self._fmem is None or self._fmem[0].shape[:2] != (b, 2 * k):
            self._fmem = (np.zeros((b, 2 * k, 2)), np.zeros((b, 2 * k), dtype=bool), np.zeros((b, 2 * k, 2)))
        f_xy, f_ok, f_vel = self._fmem
        f_xy += (f_vel - own_v[:, None, :]) * cfg.dt
        cur_xy = fr[..., 1:3] * cfg.d_comm
        gap = np.hypot(*(f_xy[:, :, None, :] - cur_xy[:, None, :, :]).transpose(3, 0, 1, 2))  # (B, 2K, K)
        matched = ((gap < 100.0) & fr_mask[:, None, :]).any(axis=2)  # still in range: a current row
        inside = np.hypot(f_xy[..., 0], f_xy[..., 1]) <= 0.9 * cfg.d_comm
        if self.failure_spots:
            # A friend seen last step well inside my range and gone now failed (it cannot have left).
            failed = f_ok & inside & ~matched
            failed[:, :k] = False
            self._record_failures(f_xy, failed, own_v)
        f_ok &= ~inside & ~matched
        kept_ok, kept_xy, kept_vel = _valid_first(f_ok, k, f_xy, f_vel)
        cur_vel = _absolute_velocity(own_v, fr, vmax)
        # Out of range a friend usually hunts an evader at the evader's drift: dead-reckon it no faster.
        cur_vel = _cap_speed(cur_vel, self.rally_speed * cfg.effective_evader_v_max())
        f_xy[:] = np.concatenate([kept_xy, cur_xy], axis=1)
        f_vel[:] = np.concatenate([kept_vel, cur_vel], axis=1)
        f_ok[:] = np.concatenate([kept_ok, fr_mask], axis=1)
        return _nearest(f_xy[:, :k], f_ok[:, :k])  # the kept rows: friends out of range

    def _record_failures(self, f_xy: np.ndarray, failed: np.ndarray, own_v: np.ndarray) -> None:
        """``failure_spots``: add where friends failed in my view (fixed in the world); old spots stay first."""
        b, m = failed.shape
        if self._fail is None or self._fail[0].shape[0] != b:
            self._fail = (np.zeros((b, m // 2, 2)), np.zeros((b, m // 2), dtype=bool))
        s_xy, s_ok = self._fail
        s_xy -= own_v[:, None, :] * self.config.dt  # a failed USV coasts to rest: fixed in the world
        both_xy = np.concatenate([s_xy, f_xy], axis=1)
        both_ok = np.concatenate([s_ok, failed], axis=1)
        s_ok[:], s_xy[:] = _valid_first(both_ok, s_ok.shape[1], both_xy)

    def _failure_spot(self, b: int) -> tuple[np.ndarray, np.ndarray]:
        """The nearest spot where a friend failed that I have not been to yet (B, 2), and whether any (B,)."""
        if self._fail is None or self._fail[0].shape[0] != b:
            return np.zeros((b, 2)), np.zeros(b, dtype=bool)
        s_xy, s_ok = self._fail
        # Been there: what it watched is not in sight.
        s_ok &= np.hypot(s_xy[..., 0], s_xy[..., 1]) > self.forget_fraction * self.config.d_obs
        return _nearest(s_xy, s_ok)

    def __call__(self, obs: Mapping[str, np.ndarray], episode_start: np.ndarray | None = None) -> np.ndarray:
        """Actions for a batch of observations.

        The policy remembers where it last saw evaders; pass ``episode_start`` (or call
        :meth:`reset`) when episodes begin.

        :param obs: batch-first observation dict with the local keys of ``usv_hunt_v0``.
        :param episode_start: optional (B,) bool, rows whose episode starts with this observation.
        :return: (B, 2) actions in [-1, 1].
        """
        if episode_start is not None:
            self.reset(episode_start)
        cfg = self.config
        vmax = cfg.usv_v_max
        ev, ev_mask = obs["evaders"], obs["evaders_mask"] > 0.5
        fr, fr_mask = obs["friends"], obs["friends_mask"] > 0.5
        b = ev.shape[0]
        rows = np.arange(b)
        own_v = obs["self"][:, :2] * vmax
        own_speed = np.hypot(own_v[:, 0], own_v[:, 1])
        ev_xy = ev[..., 1:3] * cfg.d_obs  # relative to me
        ev_d = ev[..., 0] * cfg.d_obs
        ev_vel = _absolute_velocity(own_v, ev, vmax)
        fr_xy = fr[..., 1:3] * cfg.d_comm

        # Target: count the friends already around each evader I see (within group_radius d_cap, not only
        # d_cap as kappa does, so that hunters on their way count). Join groups that still need
        # hunters, skip full ones, and stay with an evader whose ring I belong to.
        n_req = cfg.n_required
        fr_to_ev = np.hypot(*(fr_xy[:, None, :, :] - ev_xy[:, :, None, :]).transpose(3, 0, 1, 2))  # (B, M, K)
        hunters = ((fr_to_ev < self.group_radius * cfg.d_cap) & fr_mask[:, None, :]).sum(axis=2)
        mine = ev_d < self.group_radius * cfg.d_cap
        full = (hunters >= n_req) & ~mine
        cost = ev_d - self.join_weight * np.minimum(hunters, n_req - 1) - self.demand_weight * ev[..., 8]
        cost = cost + np.where(full, 1e4, 0.0) - np.where(ev_d < cfg.d_cap, 1e3, 0.0)
        cost = np.where(ev_mask, cost, np.inf)
        tgt = np.argmin(cost, axis=1)
        has_tgt = ev_mask[rows, tgt]
        t_xy = ev_xy[rows, tgt]
        t_vel = ev_vel[rows, tgt]

        # Hunters of my target: friends near it, plus me. With a full ring (n_req or more),
        # equalise my two azimuth gaps. With fewer, herd: spread over an arc on the far side
        # of the target from my friends, so that its flight drives it towards them.
        near = fr_mask & (fr_to_ev[rows, tgt] < self.group_radius * cfg.d_cap)
        az_me = np.arctan2(-t_xy[:, 1], -t_xy[:, 0])
        f_rel = fr_xy - t_xy[:, None, :]
        az_f = np.arctan2(f_rel[..., 1], f_rel[..., 0])
        delta = np.mod(az_f - az_me[:, None], 2 * np.pi)  # ccw offset of each friend from me
        ccw = np.where(near, delta, np.inf).min(axis=1)
        cw = 2 * np.pi - np.where(near, delta, 0.0).max(axis=1)
        n_hunt = near.sum(axis=1) + 1
        shift = np.where(n_hunt == 1, 0.0, np.clip((ccw - cw) / 2.0, -1.2, 1.2))
        slot_az = az_me + shift

        others = fr_mask & ~near
        far_c = np.where(others[..., None], fr_xy, 0.0).sum(1) / np.maximum(others.sum(1), 1)[:, None]
        herd_to = others.any(axis=1)
        if self.pack_memory:
            far_c, herd_to = self._pack_centroid(fr, others, far_c, own_v, has_tgt)
        away = t_xy - far_c
        far_az = np.arctan2(away[:, 1], away[:, 0])
        rel_me = wrap_angle(az_me - far_az)
        rank = (wrap_angle(az_f - far_az[:, None]) < rel_me[:, None]) & near
        arc = self.herd_arc * (n_hunt - 1) / np.maximum(cfg.n_required - 1, 1)
        herd_az = far_az - arc / 2 + arc * rank.sum(axis=1) / np.maximum(n_hunt - 1, 1)
        herding = (n_hunt < cfg.n_required) & herd_to
        slot_az = np.where(herding, herd_az, slot_az)
        slot = t_xy + self.ring * np.stack([np.cos(slot_az), np.sin(slot_az)], axis=1)
        v_hunt = t_vel + self.gain * slot

        # No evader in sight: go where evaders were last seen (dead-reckoned, in a frame that
        # moves with me), forgetting a spot once I am close enough to see it is empty; with no
        # memory either, close on the friends' centroid (where they are, the hunt is).
        # Remembered evaders are dead-reckoned with their last seen velocity and expire after
        # ``memory_s`` seconds (a captured one would otherwise be chased off to infinity).
        mem_xy, mem_ok, mem_age, mem_vel = self._memory(b, 2 * ev.shape[1])
        mem_xy += (mem_vel - own_v[:, None, :]) * cfg.dt
        mem_age += cfg.dt
        k = ev.shape[1]
        if self.memory_push:
            if self._mpush is None or self._mpush.shape != mem_ok.shape:
                self._mpush = np.zeros(mem_ok.shape)
            pushes = self._mpush
            # A spot out of sight since the last step that comes into my view empty: the evader went on
            # further than dead-reckoned (it slows down gradually), so look one view further along.
            spot_d = np.hypot(mem_xy[..., 0], mem_xy[..., 1])
            near_ev = np.hypot(*(mem_xy[:, :, None, :] - ev_xy[:, None, :, :]).transpose(3, 0, 1, 2)) < cfg.d_cap
            seen_near = (near_ev & ev_mask[:, None, :]).any(axis=2)
            spd = np.hypot(mem_vel[..., 0], mem_vel[..., 1])
            can = mem_ok & (spot_d <= self.forget_fraction * cfg.d_obs) & ~seen_near & (pushes >= 1.0)
            can &= (spd > 0.1) & (mem_age > 1.5 * cfg.dt)
            step = cfg.d_obs * mem_vel / np.maximum(spd, 1e-9)[..., None]
            mem_xy += np.where(can[..., None], step, 0.0)
            pushes -= can
        # What I can see replaces what I remembered inside my view; the rest is kept.
        mem_ok &= np.hypot(mem_xy[..., 0], mem_xy[..., 1]) > self.forget_fraction * cfg.d_obs
        mem_ok &= mem_age <= self.memory_s
        pushes = (self._mpush,) if self.memory_push else ()
        kept_ok, kept_xy, kept_age, kept_vel, *kept_push = _valid_first(mem_ok, k, mem_xy, mem_age, mem_vel, *pushes)
        if self.memory_push:
            self._mpush[:] = np.concatenate([kept_push[0], np.full(ev_mask.shape, self.memory_push)], axis=1)
        if self.lost_speed < 1.0:
            # Out of sight the evader is usually out of every USV's threat radius too, and then it
            # keeps its heading at half speed: dead-reckon it no faster than lost_speed * v_max.
            kept_vel = _cap_speed(kept_vel, self.lost_speed * cfg.effective_evader_v_max())
        mem_vel[:] = np.concatenate([kept_vel, ev_vel], axis=1)
        mem_xy[:] = np.concatenate([kept_xy, ev_xy], axis=1)
        mem_age[:] = np.concatenate([kept_age, np.zeros_like(ev_mask, dtype=float)], axis=1)
        mem_ok[:] = np.concatenate([kept_ok, ev_mask], axis=1)
        # Only out-of-sight memories guide the search (what is in sight is hunted directly).
        out_of_sight = mem_ok.copy()
        out_of_sight[:, k:] = False
        mem_d = np.where(out_of_sight, np.hypot(mem_xy[..., 0], mem_xy[..., 1]), np.inf)
        near_mem = np.argmin(mem_d, axis=1)
        has_mem = np.isfinite(mem_d[rows, near_mem])
        mem_goal = mem_xy[rows, near_mem]
        if self.rally or self.failure_spots:
            rally_goal, has_rally = self._friend_memory(fr, fr_mask, own_v)
        if self.failure_spots:
            # What a friend that failed was watching is likely still near where it failed: search there
            # too, nearest spot first (docs/results.md, section 44).
            fs_goal, has_fs = self._failure_spot(b)
            fs_d = np.where(has_fs, np.hypot(fs_goal[:, 0], fs_goal[:, 1]), np.inf)
            use_fs = fs_d < mem_d[rows, near_mem]
            mem_goal = np.where(use_fs[:, None], fs_goal, mem_goal)
            has_mem = has_mem | use_fs
        if self.observed_memory and "evader_memory" in obs:
            # Each coordinate saturates at +-d_comm: a spot beyond it is nearer and turned towards a
            # diagonal, so the choice leans to far observed spots (as measured in docs/results.md 36).
            seen_xy = obs["evader_memory"][..., 1:3] * cfg.d_comm
            fresh = (obs["evader_memory_mask"] > 0.5) & (obs["evader_memory"][..., 5] * cfg.t_max <= self.memory_s)
            seen_d = np.where(fresh, np.hypot(seen_xy[..., 0], seen_xy[..., 1]), np.inf)
            near_seen = np.argmin(seen_d, axis=1)
            # against the goal chosen so far: a failure spot (failure_spots) as well as my own memory
            goal_d = np.where(use_fs, fs_d, mem_d[rows, near_mem]) if self.failure_spots else mem_d[rows, near_mem]
            if not self.own_memory:
                # Without my own memory of evaders, the failure spots (if on) are all I remember.
                has_mem = has_fs if self.failure_spots else np.zeros_like(has_mem)
                if self.failure_spots:
                    mem_goal, goal_d = np.where(has_fs[:, None], fs_goal, mem_goal), fs_d
            use_seen = seen_d[rows, near_seen] < np.where(has_mem, goal_d, np.inf)
            mem_goal = np.where(use_seen[:, None], seen_xy[rows, near_seen], mem_goal)
            has_mem = has_mem | use_seen
        # No memory: follow the nearest friend that is far and on the move (likely tailing an
        # evader I cannot see), else gather near the friends' centroid.
        fr_speed = own_speed[:, None] + fr[..., 3] * vmax
        fr_d = fr[..., 0] * cfg.d_comm
        chaser = fr_mask & (fr_speed > self.chase_speed) & (fr_d > 300.0)
        near_chaser = np.argmin(np.where(chaser, fr_d, np.inf), axis=1)
        has_chaser = chaser[rows, near_chaser]
        centroid = np.where(fr_mask[..., None], fr_xy, 0.0).sum(1) / np.maximum(fr_mask.sum(1), 1)[:, None]
        c_dist = np.hypot(centroid[:, 0], centroid[:, 1])
        goal = np.where(has_chaser[:, None], fr_xy[rows, near_chaser], centroid)
        if self.rally:
            # Friends out of range are where the other hunts are: a pair short of a ring is found by
            # going where they were last seen, not by waiting (docs/results.md, section 44).
            if self.rally == 1.0:  # after my memories and the chasers in view
                has_rally &= ~has_chaser
            else:  # 2: before my memories too
                has_mem = has_mem & ~has_rally
            goal = np.where(has_rally[:, None], rally_goal, goal)
            has_chaser = has_chaser | has_rally  # searched at full speed, as a chaser is
        goal = np.where(has_mem[:, None], mem_goal, goal)
        speed = np.where(has_mem | has_chaser, vmax, vmax * np.clip((c_dist - 200.0) / 200.0, 0.0, 1.0))
        v_search = speed[:, None] * goal / np.maximum(np.hypot(goal[:, 0], goal[:, 1]), 1e-6)[:, None]
        if self.search_outward > 0.0:
            # Away from the friends' centroid: a broken fleet's lost evaders fled outwards, and packed
            # together its USVs' views overlap. With no friend in view, on along my own heading.
            heading = np.where(own_speed[:, None] > 1e-6, own_v, np.array([1.0, 0.0]))
            out = np.where(fr_mask.any(axis=1)[:, None] & (c_dist[:, None] > 1e-6), -centroid, heading)
            out = self.search_outward * vmax * out / np.maximum(np.hypot(out[:, 0], out[:, 1]), 1e-6)[:, None]
            v_search = np.where((has_mem | has_chaser)[:, None], v_search, out)
        if self.sweep > 0.0:
            # Idle: cruise on with the friends in view, along our mean heading (they align like a flock),
            # so that a gathered fleet sweeps the sea instead of waiting where its last evader was lost.
            fr_vel = _absolute_velocity(own_v, fr, vmax)
            flock = own_v + np.where(fr_mask[..., None], fr_vel, 0.0).sum(1)
            prev = obs["self"][:, 2:4]
            flock = np.where(np.hypot(flock[:, 0], flock[:, 1])[:, None] > 0.5, flock, prev + 1e-6)
            flock = self.sweep * vmax * flock / np.maximum(np.hypot(flock[:, 0], flock[:, 1]), 1e-9)[:, None]
            v_search = np.where((has_mem | has_chaser)[:, None], v_search, v_search + flock)
        v_des = np.where(has_tgt[:, None], v_hunt, v_search)

        # Separation from friends that are too close.
        v_des += vmax * separation_push(obs, cfg, self.separation)

        action = v_des / vmax
        norm = np.maximum(np.hypot(action[:, 0], action[:, 1]), 1.0)
        return (action / norm[:, None]).astype(np.float32)


SCRIPTED_POLICIES = {"random": RandomPolicy, "heuristic": HeuristicPolicy}


def parse_heuristic_spec(spec: str) -> dict[str, float] | None:
    """The keyword arguments of a ``heuristic:NAME=VALUE:...`` spec; None if it names no heuristic.

    ``heuristic`` alone is the default heuristic (``{}``); ``heuristic:group_radius=2.5`` the one of
    before 2026-12-14. Used by the benchmark scripts' ``--policies`` and ``--teachers``.

    :param spec: e.g. ``"heuristic:group_radius=2.5:gain=0.05"``.
    :raises ValueError: on a malformed item, an unknown parameter or a value out of range.
    """
    name, _, rest = spec.strip().partition(":")
    if name != "heuristic":
        return None
    kwargs: dict[str, float] = {}
    for item in filter(None, rest.split(":")):
        key, sep, value = item.partition("=")
        try:
            if not sep:
                raise ValueError
            kwargs[key.strip()] = float(value)
        except ValueError:
            raise ValueError(f"{spec!r}: {item!r} must be NAME=NUMBER, e.g. heuristic:group_radius=2.5") from None
    try:
        return HeuristicPolicy.check_params(kwargs)
    except ValueError as err:
        raise ValueError(f"{spec!r}: {err}") from None


def parse_policy_specs(
    text: str, names: Collection[str] = (), paths: bool = False
) -> dict[str, dict[str, float] | None]:
    """A comma-separated list of policies, as the benchmark scripts' ``--policies`` take it.

    :param text: e.g. ``"heuristic,heuristic:group_radius=2.5,pretrained"``.
    :param names: other names allowed (e.g. ``("random", "pretrained")``).
    :param paths: allow paths of existing files (checkpoints).
    :return: each item (in order, once) with its heuristic keyword arguments, None if it is not a
        heuristic.
    :raises ValueError: on an empty list, a bad heuristic spec (see :func:`parse_heuristic_spec`) or
        an item that is none of the allowed kinds, naming them.
    """
    out: dict[str, dict[str, float] | None] = {}
    for spec in filter(None, (s.strip() for s in text.split(","))):
        out[spec] = parse_heuristic_spec(spec)
        if out[spec] is None and spec not in names and not (paths and Path(spec).exists()):
            kinds = ", ".join(["heuristic", "heuristic:NAME=VALUE", *names])
            kinds += " or a checkpoint path" if paths else ""
            if paths and (spec.endswith(".zip") or "/" in spec):  # meant as a path: say so
                raise ValueError(f"checkpoint {spec!r} not found (policies are {kinds})")
            raise ValueError(f"unknown policy {spec!r}; choose from {kinds}")
    if not out:
        raise ValueError("no policy given; e.g. heuristic")
    return out
