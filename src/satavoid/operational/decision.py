"""The decision head of the operational profile's learned controllers (docs/operational.md,
"Learned controllers").

An operator's decision at a CDM is whether to manoeuvre now and how hard; the burn that
achieves it is geometry. The learned controllers choose the first two and the shared
least-delta-v solver (`burns.min_norm_burn`, `burns.min_norm_burn_multi`, the rule's and
the oracle's) computes the third:

    fire at CDM k with target Pc tau  ->  the least burn at t_k that brings CDM k's combined
    Pc, with the burns made so far (linear model), to tau (no burn if it already is <= tau)

- "discrete" (`Discrete(1 + n)`; DQN, and PPO by default): 0 waits; action i >= 1 fires
  with log10 tau = `operational.learned.targets_log10[i - 1]`.
- "box" (`Box(2)`, each in [-1, 1]; PPO with `operational.learned.ppo.action: box`): fire
  when a[0] > 0; log10 tau = lo + (a[1] + 1) / 2 (hi - lo), [lo, hi] =
  `operational.learned.target_log10`.

The observation, the reward and the event streams are `operational.env`'s
(`satavoid.operational.env`): only the action changes. Every piece of the head is a
function of the action and the core's state (what the agent has seen), so a saved model
plus these params is the whole controller.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from satavoid.operational.burns import min_norm_burn, min_norm_burn_multi
from satavoid.operational.env import OperationalCore, OperationalVecEnv

KINDS = ("box", "discrete")


def action_space(kind: str, learned) -> spaces.Space:
    if kind == "box":
        return spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
    if kind == "discrete":
        return spaces.Discrete(1 + len(learned.targets_log10))
    raise ValueError(f"decision head kind must be one of {KINDS}, got {kind!r}")


def decode(actions, kind: str, learned) -> tuple[np.ndarray, np.ndarray]:
    """(fire (B,) bool, log10 target Pc (B,)) of a batch of actions."""
    if kind == "box":
        a = np.clip(np.asarray(actions, float).reshape(-1, 2), -1.0, 1.0)
        lo, hi = learned.target_log10
        return a[:, 0] > 0.0, lo + 0.5 * (a[:, 1] + 1.0) * (hi - lo)
    if kind == "discrete":
        i = np.asarray(actions).reshape(-1).astype(np.int64)
        n = len(learned.targets_log10)
        if ((i < 0) | (i > n)).any():
            raise ValueError(f"discrete decision actions must be in [0, {n}], got {i}")
        tg = np.concatenate([[0.0], np.asarray(learned.targets_log10, float)])
        return i > 0, tg[i]
    raise ValueError(f"decision head kind must be one of {KINDS}, got {kind!r}")


def last_chance(core: OperationalCore, fire, log10_target, last_chance_log10,
                pc_threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """(fire, log10 target) with the last chance applied: a row at its final CDM
    (k = K - 1) that waits while the Pc, burns so far included, is above `pc_threshold`
    fires with target 10^`last_chance_log10` instead (`operational.learned.<algo>.
    last_chance_log10`; None returns the decision unchanged). A wait there cannot be made
    up for: no CDM follows, and that Pc is the event's final one."""
    fire = np.asarray(fire, bool).reshape(core.n)
    lt = np.asarray(log10_target, float).reshape(core.n)
    if last_chance_log10 is None:
        return fire, lt
    force = ~fire & (core.k == core.K - 1)
    if force.any():
        force &= core.pc_now() > pc_threshold
    return fire | force, np.where(force, float(last_chance_log10), lt)


def least_burn_rtn(core: OperationalCore, fire, log10_target) -> np.ndarray:
    """RTN burns (B, 3) at every row's current CDM time: for the rows that fire, the least
    burn bringing the current CDM's combined Pc (burns so far included) to 10^log10_target
    (one threat: `min_norm_burn`; several: `min_norm_burn_multi`); zero elsewhere and where
    the Pc already meets the target. Fuel-cut (`OperationalCore.fuel_cut`)."""
    fire = np.asarray(fire, bool).reshape(core.n)
    tgt = 10.0 ** np.asarray(log10_target, float).reshape(core.n)
    dv = np.zeros((core.n, 3))
    rows = np.flatnonzero(fire & (core.pc_now() > tgt))
    if len(rows):
        k = np.minimum(core.k[rows], core.K - 1)
        r = core.r_rel[rows, :, k] - core.shift[rows, None]
        v, act = core.v_rel[rows], core.active[rows]
        cov, g = core.cov[rows, :, k], core.stm[rows, k]
        n_dir, hbr = core.cfg.solver_directions, core.cfg.hbr_m
        single = act.sum(axis=1) == 1
        s = np.flatnonzero(single)
        if len(s):  # the one-threat path of the rule (slot 0 is always active)
            dv[rows[s]] = min_norm_burn(r[s, 0], v[s, 0], g[s], cov_m2=cov[s, 0], hbr_m=hbr,
                                        pc_target=tgt[rows[s]], n_dir=n_dir).dv_mps
        for j in np.flatnonzero(~single):
            dv[rows[j]] = min_norm_burn_multi(r[j:j + 1], v[j:j + 1], g[j:j + 1],
                                              cov[j:j + 1], act[j:j + 1], hbr,
                                              float(tgt[rows[j]]), n_dir)[0]
        # ECI -> the agent's RTN at t_k (the core's basis rows)
        dv[rows] = np.einsum("bij,bj->bi", core.basis[rows, k], dv[rows])
    return core.fuel_cut(dv)


def head_kind(learned, algo: str) -> str:
    """The decision head of `algo`: DQN's is discrete, PPO's `learned.ppo.action`."""
    return learned.ppo.action if algo == "ppo" else "discrete"


class DecisionVecEnv(OperationalVecEnv):
    """`OperationalVecEnv` with the decision head: kind "box" (PPO) or "discrete" (DQN).
    algo ("ppo", "dqn"): whose controller it flies, so its last chance
    (`operational.learned.<algo>.last_chance_log10`, `last_chance`) is applied. Without
    algo, params that give a last chance to an algorithm with this head are an error (the
    env would fly that policy without it)."""

    def __init__(self, params, n_envs: int, kind: str, seed: int | None = None, ep=None,
                 fm=None, algo: str | None = None):
        super().__init__(params, n_envs, seed=seed, ep=ep, fm=fm)
        self.kind = kind
        self.learned = self.params.operational.learned
        self.action_space = action_space(kind, self.learned)
        if algo is None:
            lc = [a for a in ("ppo", "dqn") if getattr(self.learned, a).last_chance_log10
                  is not None and head_kind(self.learned, a) == kind]
            if lc:
                raise ValueError(f"DecisionVecEnv: the params give {', '.join(lc)} a last "
                                 "chance (operational.learned.<algo>.last_chance_log10); "
                                 "pass algo= to fly it with it")
            self.last_chance_log10 = self.last_chance_cost = None
        else:
            if head_kind(self.learned, algo) != kind:
                raise ValueError(f"DecisionVecEnv: {algo}'s decision head is "
                                 f"{head_kind(self.learned, algo)!r}, not {kind!r}")
            self.last_chance_log10 = getattr(self.learned, algo).last_chance_log10
            self.last_chance_cost = getattr(self.learned, algo).last_chance_cost
        self._forced = np.zeros(self.core.n, bool)

    def _burn(self, actions) -> np.ndarray:
        fire, lt = decode(actions, self.kind, self.learned)
        forced, lt = last_chance(self.core, fire, lt, self.last_chance_log10,
                                 self.params.operational.pc_threshold)
        self._forced = forced & ~fire  # the rows the last chance made fire
        return least_burn_rtn(self.core, forced, lt)

    def step_wait(self):
        """`OperationalVecEnv.step_wait`, and with `last_chance_cost` every burn the last
        chance forced costs that much more: in the step's reward, the info's
        "last_chance_cost" and, that step being the episode's last, its return."""
        obs, rew, done, infos = super().step_wait()
        if self.last_chance_cost is None:
            return obs, rew, done, infos
        extra = -float(self.last_chance_cost) * self._forced
        for i, info in enumerate(infos):
            info["last_chance_cost"] = float(extra[i])
            if "episode" in info:
                info["episode"]["r"] += float(extra[i])
        return obs, (rew + extra).astype(np.float32), done, infos
