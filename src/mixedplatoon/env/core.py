"""The batched core of the module environments: B independent subsystems in one numpy step.

Subsystem = the module leader (a recorded trajectory replayed exactly, physics.rollout style)
followed by k CAVs moved by the one bounded ballistic step of physics.kinematics
(docs/spec.md §4). The module contract (module.spec.ModuleSpec: observation layout, action
law 'direct' or 'residual-ctgff', safety cap) turns the state into observations and the
policy output into accelerations. Both the single gymnasium environment (B = 1) and the vector
environments wrap this class, so their semantics are identical by construction.

Episodes (docs/spec.md §6): sub-environment b, episode e draws its leader and a start sample from a
counter-based hash of (seed_b, e) (SplitMix64), so episode contents do not depend on how many
sub-environments run beside it. Followers start in equilibrium (v_i = v_leader(0),
d_i = v_i tau* + l_i + (l_pred - l_v), accel 0). An episode ends on collision (some gap <= 0:
terminated) or at the end of its segment (``episode_steps`` transitions, or the leader's end
when None: truncated).

Domain randomisation (option ``randomization``, env.randomization; off by default): per
episode and sub-environment a condition (actuator lag, V2X delay, speed / position noise,
packet loss) is drawn from the same hash, and the CAVs observe and act through it with the
semantics of physics.channel (its ``receive`` is the message path here too): noise on every
position and speed they observe (speeds floored at 0), the observation delayed by whole
steps, the last message held when a packet is lost (never at the episode's first step), and
the exact first-order lag on the command before the simulator's bounds. The policy's
observation and the residual prior see that message; reward, collisions and the leader use the
true state. Noise and loss come from a numpy Generator seeded per episode and drawn in
CavChannel's order at reset, so ``simulate`` with ``episode_options(row)`` reproduces the episode.

The V2X option (module.v2x, block ``v2x_ahead``) needs a pool whose leaders carry their recorded
vehicle ahead (env.leaders.connected_pool); its broadcast is one more column of the message.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from mixedplatoon.env.leaders import LeaderError, LeaderPool
from mixedplatoon.env.randomization import DomainRandomization, get_randomization
from mixedplatoon.env.reward import RewardConfig, module_reward
from mixedplatoon.module.ops import ObservationBuilder
from mixedplatoon.module.spec import ActionSpec, ModuleSpec, ObservationLayout
from mixedplatoon.module.v2x import RecordedAhead, V2XError, ahead_inputs, uses_v2x
from mixedplatoon.physics.channel import receive
from mixedplatoon.physics.equilibrium import spacing_error_m
from mixedplatoon.physics.kinematics import bounded_ballistic_step, lag_factor, lagged_command
from mixedplatoon.seeding import splitmix64
from mixedplatoon.units import (
    DT_S,
    MAX_MODULE_SIZE,
    STANDSTILL_SPACING_M,
    TIME_GAP_S,
    VEHICLE_LENGTH_M,
)

if TYPE_CHECKING:
    from mixedplatoon.physics.rollout import SimulationOptions

PAPER_EPISODE_STEPS = 218


class ModuleCore:
    """B subsystems of module M_k. State arrays (B, k+1), column 0 the module leader."""

    def __init__(self, k: int, leaders: Any, num_envs: int = 1, reward: RewardConfig | None = None,
                 obs_variant: str = "paper", episode_steps: int | None = PAPER_EPISODE_STEPS,
                 guided_leaders: Any = None, guided_episodes: int = 0,
                 action: ActionSpec | None = None,
                 randomization: DomainRandomization | str | None = None,
                 spec: ModuleSpec | None = None):
        if not 1 <= int(k) <= MAX_MODULE_SIZE:
            raise ValueError(f"module size k must be in 1..{MAX_MODULE_SIZE}, got {k}")
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        if episode_steps is not None and episode_steps < 1:
            raise ValueError(f"episode_steps must be >= 1 or None, got {episode_steps}")
        self.k = int(k)
        self.num_envs = int(num_envs)
        self.reward_cfg = reward or RewardConfig()
        # the module contract (module.spec): given whole, or from obs_variant + action
        if spec is None:
            spec = ModuleSpec(self.k, ObservationLayout(obs_variant), action or ActionSpec())
        elif spec.k != self.k:
            raise ValueError(f"spec of M_{spec.k} for an env of M_{self.k}")
        self.spec = spec
        self.action_spec = spec.action
        self.obs_variant = spec.observation.variant
        self.obs_size = spec.obs_dim
        self._observe = ObservationBuilder(spec, self.num_envs)
        self.episode_steps = episode_steps
        need = 2 if episode_steps is None else episode_steps + 1
        main = self._usable(LeaderPool.coerce(leaders), need, "leaders")
        self.n_main = main.size
        self.guided_episodes = int(guided_episodes) if guided_leaders is not None else 0
        if guided_leaders is not None:
            guided = self._usable(LeaderPool.coerce(guided_leaders), need, "guided leaders")
            self.n_guided = guided.size
            self.pool = main.concat(guided)
        else:
            self.n_guided = 0
            self.pool = main
        # the V2X option (module.v2x): the recorded vehicle ahead of every leader, one extra
        # column (k + 1) of the CAVs' message when the channel is randomised
        self.v2x = uses_v2x(spec)
        if self.v2x and self.pool.ahead is None:
            ids = ", ".join(self.pool.ids[:3]) if self.pool.ids else f"{self.pool.size} leaders"
            raise V2XError(f"observation block 'v2x_ahead' needs a recorded connected vehicle "
                           f"ahead of every module leader, and leaders {ids} have none: use "
                           "env.leaders.connected_pool (recorded pairs) or "
                           "training_pool(connected_ahead=True)")
        self.ahead = RecordedAhead.from_profiles(self.pool.ahead) if self.v2x else None
        dr = get_randomization(randomization)
        self.randomization = dr if dr is not None and dr.active else None
        self._alloc()

    @staticmethod
    def _usable(pool: LeaderPool, need: int, what: str) -> LeaderPool:
        ok = pool.n_samples >= need
        if not ok.any():
            raise LeaderError(
                f"no {what} trajectory has the {need} samples an episode needs "
                f"(longest: {int(pool.n_samples.max())})"
            )
        if ok.all():
            return pool
        return pool.take(np.flatnonzero(ok))

    def _alloc(self) -> None:
        b, k = self.num_envs, self.k
        self.seeds = np.zeros(b, np.uint64)
        self.episode = np.full(b, -1, np.int64)
        self.leader = np.zeros(b, np.int64)
        self.offset = np.zeros(b, np.int64)
        self.t = np.zeros(b, np.int64)
        self.horizon = np.zeros(b, np.int64)
        self.x = np.zeros((b, k + 1))
        self.v = np.zeros((b, k + 1))
        self.a = np.zeros((b, k + 1))  # col 0: leader's current accel; 1..k: previous effective
        self.lengths = np.full((b, k), VEHICLE_LENGTH_M)  # length of each CAV's predecessor
        n_d = self.reward_cfg.window_steps
        self.sq_cav = np.zeros((b, k))
        self.sq_lead = np.zeros(b)
        self.window_count = np.zeros(b, np.int64)
        if self.reward_cfg.stability_check == "trailing":
            self.ring_cav = np.zeros((b, n_d, k))
            self.ring_lead = np.zeros((b, n_d))
        self.ep_return = np.zeros(b)
        self.ep_collided = np.zeros(b, bool)
        self.finished = np.zeros(b, bool)
        if self.randomization is not None:
            dr = self.randomization
            n_t = (self.episode_steps if self.episode_steps is not None
                   else int(self.pool.n_samples.max()) - 1) + 1
            m = dr.max_delay + 1
            v = k + 1 + self.v2x  # message columns: leader, CAVs (and the vehicle ahead)
            self.dr_lag = np.zeros(b)
            self.dr_alpha = np.ones((b, 1))
            self.dr_delay = np.zeros(b, np.int64)
            self.dr_speed_std = np.zeros(b)
            self.dr_pos_std = np.zeros(b)
            self.dr_loss = np.zeros(b)
            self.dr_seed = np.zeros(b, np.int64)
            self.noise_x = np.zeros((b, n_t, v))
            self.noise_v = np.zeros((b, n_t, v))
            self.loss_u = np.ones((b, n_t))
            self.hist_x = np.zeros((b, m, v))
            self.hist_v = np.zeros((b, m, v))
            self.hist_a = np.zeros((b, m, v))
            self.seen_x = np.zeros((b, v))
            self.seen_v = np.zeros((b, v))
            self.seen_a = np.zeros((b, v))
            self.actual = np.zeros((b, k))

    # -- state that must survive a checkpoint -------------------------------------------------
    _STATE = ("seeds", "episode", "leader", "offset", "t", "horizon", "x", "v", "a", "lengths",
              "sq_cav", "sq_lead", "window_count", "ep_return", "ep_collided", "finished")

    _DR_STATE = ("dr_lag", "dr_alpha", "dr_delay", "dr_speed_std", "dr_pos_std", "dr_loss",
                 "dr_seed", "noise_x", "noise_v", "loss_u", "hist_x", "hist_v", "hist_a",
                 "seen_x", "seen_v", "seen_a", "actual")

    def get_state(self) -> dict[str, np.ndarray]:
        names = list(self._STATE)
        if self.reward_cfg.stability_check == "trailing":
            names += ["ring_cav", "ring_lead"]
        if self.randomization is not None:
            names += list(self._DR_STATE)
        state = {n: getattr(self, n).copy() for n in names}
        # observation blocks with a memory (the leader history): resuming mid-episode needs it
        state.update({f"obs.{key}": v for key, v in self._observe.get_state().items()})
        return state

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        blocks = {key[4:]: v for key, v in state.items() if key.startswith("obs.")}
        if blocks:
            self._observe.set_state(blocks)
        for name, value in state.items():
            if name.startswith("obs."):
                continue
            cur = getattr(self, name)
            if cur.shape != np.shape(value):
                raise ValueError(f"core state {name}: shape {np.shape(value)} != {cur.shape}")
            cur[...] = value

    # -- episodes -----------------------------------------------------------------------------
    def reset(self, mask: np.ndarray | None = None, seeds: Any = None) -> np.ndarray:
        """Start a new episode in the rows of ``mask`` (all when None); return the observation.

        With ``seeds`` (one per selected row) the rows restart their episode counter at 0;
        without, each selected row moves on to its next episode.
        """
        rows = np.arange(self.num_envs) if mask is None else np.flatnonzero(mask)
        if seeds is not None:
            s = np.asarray(seeds, dtype=np.int64).reshape(-1)
            if s.shape[0] != rows.shape[0]:
                raise ValueError(f"{s.shape[0]} seeds for {rows.shape[0]} environments")
            if np.any(s < 0):
                raise ValueError(f"seeds must be >= 0, got {s.tolist()}")
            self.seeds[rows] = s.astype(np.uint64)
            self.episode[rows] = 0
        else:
            self.episode[rows] += 1
        if rows.size:
            self._start(rows)
            self._observe.reset_rows(np.isin(np.arange(self.num_envs), rows))
        return self.observe()

    def _start(self, rows: np.ndarray) -> None:
        pool = self.pool
        ep = self.episode[rows].astype(np.uint64)
        with np.errstate(over="ignore"):
            h1 = splitmix64(splitmix64(self.seeds[rows]) ^ (ep * np.uint64(0xD1B54A32D192ED03)))
        h2 = splitmix64(h1)
        guided = self.episode[rows] < self.guided_episodes
        n_main, n_guided = np.uint64(self.n_main), np.uint64(max(self.n_guided, 1))
        leader = np.where(guided, self.n_main + (h1 % n_guided).astype(np.int64),
                          (h1 % n_main).astype(np.int64))
        n = pool.n_samples[leader]
        if self.episode_steps is None:
            offset = np.zeros_like(leader)
            horizon = n - 1
        else:
            span = (n - self.episode_steps).astype(np.uint64)  # valid offsets 0..span-1
            offset = (h2 % span).astype(np.int64)
            horizon = np.full_like(leader, self.episode_steps)
        self.leader[rows], self.offset[rows], self.horizon[rows] = leader, offset, horizon
        self.t[rows] = 0
        v0 = pool.speed_mps[leader, offset]
        spacing = v0 * TIME_GAP_S + STANDSTILL_SPACING_M
        self.x[rows, 0] = pool.position_m[leader, offset]
        # the policy spacing behind each predecessor (physics.equilibrium): a leader longer
        # than l_v pushes every CAV back by the difference (exactly 0.0 for l_v)
        excess = pool.length_m[leader] - VEHICLE_LENGTH_M
        self.x[rows, 1:] = (self.x[rows, :1] - spacing[:, None] * np.arange(1, self.k + 1)) \
            - excess[:, None]
        self.v[rows] = v0[:, None]
        self.a[rows] = 0.0
        self.a[rows, 0] = pool.accel_mps2[leader, offset]
        self.lengths[rows, 0] = pool.length_m[leader]
        self.sq_cav[rows] = 0.0
        self.sq_lead[rows] = 0.0
        self.window_count[rows] = 0
        if self.reward_cfg.stability_check == "trailing":
            self.ring_cav[rows] = 0.0
            self.ring_lead[rows] = 0.0
        self.ep_return[rows] = 0.0
        self.ep_collided[rows] = False
        self.finished[rows] = False
        if self.randomization is not None:
            self._draw_conditions(rows, splitmix64(h2))
            self._receive(rows)

    # -- domain randomisation ---------------------------------------------------------------------
    def _draw_conditions(self, rows: np.ndarray, h: np.ndarray) -> None:
        """Draw each row's condition and its whole episode of noise / loss (CavChannel order)."""
        assert self.randomization is not None  # called only with domain randomisation on
        d = self.randomization.draw(h)
        lag = d["lag_s"]
        self.dr_lag[rows] = lag
        self.dr_alpha[rows, 0] = lag_factor(lag, DT_S)
        self.dr_delay[rows] = d["delay_steps"]
        self.dr_speed_std[rows] = d["speed_noise_std"]
        self.dr_pos_std[rows] = d["position_noise_std"]
        self.dr_loss[rows] = d["packet_loss"]
        self.dr_seed[rows] = d["seed"]
        self.actual[rows] = 0.0
        n_t, v = self.noise_x.shape[1], self.noise_x.shape[2]
        for i, r in enumerate(rows):  # per episode, at reset only
            sp, sv, p = float(d["position_noise_std"][i]), float(d["speed_noise_std"][i]), \
                float(d["packet_loss"][i])
            noisy, lossy = sp > 0 or sv > 0, p > 0
            nx, nv, u = self.noise_x[r], self.noise_v[r], self.loss_u[r]
            nx[:] = 0.0
            nv[:] = 0.0
            u[:] = 1.0
            if not (noisy or lossy):
                continue
            rng = np.random.default_rng(int(d["seed"][i]))
            if noisy and lossy:
                for t in range(n_t):
                    nx[t] = rng.normal(0.0, sp, v)
                    nv[t] = rng.normal(0.0, sv, v)
                    if t > 0:
                        u[t] = rng.random()
            elif noisy:
                z = rng.standard_normal((n_t, 2, v))
                nx[:] = 0.0 + sp * z[:, 0]
                nv[:] = 0.0 + sv * z[:, 1]
            else:
                u[1:] = rng.random(n_t - 1)

    def _receive(self, rows: np.ndarray) -> None:
        """The message the CAVs of ``rows`` hold at their current step (noise, delay, loss)."""
        t = self.t[rows]
        arrived = (t == 0) | (self.loss_u[rows, t] >= self.dr_loss[rows])
        x, v, a = self.x[rows], self.v[rows], self.a[rows]
        if self.v2x:  # the vehicle ahead's broadcast: the same message (delay, loss, noise)
            ax, av, aa = self.ahead_state(rows)
            x, v, a = (np.concatenate([m, e[:, None]], axis=1)
                       for m, e in ((x, ax), (v, av), (a, aa)))
        receive((self.hist_x, self.hist_v, self.hist_a), (self.seen_x, self.seen_v, self.seen_a),
                rows, t, x, v, a, self.noise_x[rows, t],
                self.noise_v[rows, t], self.dr_delay[rows], arrived)

    def ahead_state(self, rows: np.ndarray | slice = slice(None)
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(position, speed, latest acceleration) of the recorded vehicle ahead of each row's
        leader at the current step (module.v2x: no future sample)."""
        assert self.ahead is not None  # with the V2X option only
        return self.ahead.state(self.leader[rows], self.offset[rows] + self.t[rows])

    def episode_options(self, row: int = 0) -> SimulationOptions:
        """The current episode's condition of sub-environment ``row`` as SimulationOptions."""
        from mixedplatoon.physics.rollout import SimulationOptions

        if self.randomization is None:
            return SimulationOptions()
        return SimulationOptions(
            actuator_lag_s=float(self.dr_lag[row]), v2x_delay_steps=int(self.dr_delay[row]),
            packet_loss_prob=float(self.dr_loss[row]),
            speed_noise_std_mps=float(self.dr_speed_std[row]),
            position_noise_std_m=float(self.dr_pos_std[row]), seed=int(self.dr_seed[row]))

    # -- observation ----------------------------------------------------------------------------
    def relative_state(self, x: np.ndarray | None = None,
                       v: np.ndarray | None = None) -> tuple[np.ndarray,
                       np.ndarray, np.ndarray]:
        """(gap, dv, dd) of the k CAVs, each (B, k), from the current state (docs/spec.md §4)."""
        x = self.x if x is None else x
        v = self.v if v is None else v
        spacing = x[:, :-1] - x[:, 1:]
        gap = spacing - self.lengths
        dv = v[:, :-1] - v[:, 1:]
        dd = spacing_error_m(spacing, v[:, 1:], self.lengths)
        return gap, dv, dd

    def seen_state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x, v, a) that the CAVs observe: the true state, or the randomised message."""
        if self.randomization is None:
            return self.x, self.v, self.a
        if self.v2x:
            n = self.k + 1
            return self.seen_x[:, :n], self.seen_v[:, :n], self.seen_a[:, :n]
        return self.seen_x, self.seen_v, self.seen_a

    def observe(self) -> np.ndarray:
        x, v, a = self.seen_state()
        gap, dv, dd = self.relative_state(x, v)
        if not self.v2x:
            return self._observe(v[:, 1:], gap, dv, dd, a[:, 0], a[:, 1:], step=self.t)
        if self.randomization is None:
            ax, av, aa = self.ahead_state()
        else:
            ax, av, aa = self.seen_x[:, -1], self.seen_v[:, -1], self.seen_a[:, -1]
        return self._observe(v[:, 1:], gap, dv, dd, a[:, 0], a[:, 1:], step=self.t,
                             v2x_ahead=ahead_inputs(ax, av, aa, x[:, 0]))

    # -- one transition for all B subsystems ----------------------------------------------------
    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
             dict[str, Any]]:
        """Apply accelerations (B, k) in m/s^2; return (obs, reward, terminated, truncated, info).

        obs is the observation reached (before any reset); info holds per-row arrays: the
        effective accelerations, collision flags, the episode return and length so far.
        """
        out = np.asarray(actions, dtype=float).reshape(self.num_envs, self.k)
        if not np.all(np.isfinite(out)):
            raise ValueError(f"actions must be finite, got {out[~np.isfinite(out)][:3]}")
        if np.any(self.finished):
            raise RuntimeError("step() on a finished episode: call reset() first")
        sx, sv, sa = self.seen_state()
        if self.action_spec.uses_state:
            gap0, dv0, dd0 = self.relative_state(sx, sv)
            cmd = self.spec.command(out, dd0, dv0, sa[:, :-1], gap=gap0, speed=sv[:, 1:],
                                    pred_speed=sv[:, :-1])
        else:
            cmd = out
        if self.randomization is not None:
            lagged = lagged_command(self.actual, cmd, self.dr_alpha)
            self.actual[...] = np.where(self.dr_lag[:, None] > 0, lagged, cmd)
            cmd = self.actual.copy()
        cfg = self.reward_cfg
        pool = self.pool
        v_prev = self.v[:, 1:].copy()
        x_new, v_new, a_eff = bounded_ballistic_step(self.x[:, 1:], v_prev, cmd)
        col = self.offset + self.t
        lead_a = pool.accel_mps2[self.leader, col]  # acts from t to t+1
        self.x[:, 0] = pool.position_m[self.leader, col + 1]
        self.v[:, 0] = pool.speed_mps[self.leader, col + 1]
        self.x[:, 1:] = x_new
        self.v[:, 1:] = v_new
        self.a[:, 0] = pool.accel_mps2[self.leader, col + 1]
        self.a[:, 1:] = a_eff
        gap, dv, dd = self.relative_state()

        sq_a, sq_l = a_eff * a_eff, lead_a * lead_a
        if cfg.stability_check == "window":
            self.sq_cav += sq_a
            self.sq_lead += sq_l
            self.window_count += 1
            check = self.window_count >= cfg.window_steps
            sum_cav, sum_lead = self.sq_cav, self.sq_lead
        else:
            slot = self.t % cfg.window_steps
            rows = np.arange(self.num_envs)
            self.ring_cav[rows, slot] = sq_a
            self.ring_lead[rows, slot] = sq_l
            self.window_count += 1
            check = self.window_count >= cfg.window_steps
            sum_cav, sum_lead = self.ring_cav.sum(axis=1), self.ring_lead.sum(axis=1)
        per_cav = module_reward(dd, dv, gap, v_new, v_prev, a_eff, sum_cav, sum_lead[:, None],
                                check, cfg)
        if cfg.stability_check == "window":
            self.sq_cav[check] = 0.0
            self.sq_lead[check] = 0.0
            self.window_count[check] = 0
        reward = per_cav.sum(axis=1)
        self.t += 1
        collided = np.any(gap <= 0.0, axis=1)
        terminated = collided
        truncated = (self.t >= self.horizon) & ~terminated
        self.ep_return += reward
        self.ep_collided |= collided
        self.finished |= terminated | truncated
        if self.randomization is not None:
            self._receive(np.arange(self.num_envs))
        info = {"accel": a_eff, "collision": collided, "episode_return": self.ep_return.copy(),
                "episode_length": self.t.copy(), "reward_per_cav": per_cav}
        return self.observe(), reward, terminated, truncated, info
