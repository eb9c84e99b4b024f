"""Observations built from the batched core's state, both modes scaled to O(1) and clipped.

`paper`: agent ECI position / R_GEO, velocity / v_GEO, fuel fraction, then up to
  env.obs_debris debris ECI positions / R_GEO (zero padded), as the paper has it.
`relative` (default): per debris slot, sorted by threat (objects approaching within
  env.threat_horizon_s by projected miss distance first, then the rest by distance): the
  agent-centred RTN relative position and velocity, the unit vectors of the relative
  velocity and of the projected miss vector (RTN: the line the object comes along and the
  side it passes on, i.e. the directions a dodge is made of), log relative speed, log
  projected miss, time to closest approach and a mask bit; plus fuel fraction and the
  offset (position, velocity) from the nominal slot in RTN. env.relative_slots (default: all
  env.obs_debris) keeps only the first slots of that order. No clock: the episode length is
  no part of what a policy should use.
  Directions are given as unit vectors because their magnitudes span decades: a threat
  passing 15 m away at 10 m/s has a miss vector of 0.03 r_eff-units and a velocity of 0.01
  velocity-units, too small for an MLP to read a direction from.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from satavoid.astro import constants as C
from satavoid.astro.dynamics import rtn_basis
from satavoid.env.core import approaching

CLIP = 10.0
V_GEO_MPS = float(np.sqrt(C.MU_EARTH_M3PS2 / C.R_GEO_M))
SLOT_FEATURES = 16
GLOBAL_FEATURES = 7
SPEED_REF_MPS = 1.0
TCA_SCALE_S = 1000.0
OFFSET_SCALE_M = 10_000.0
OFFSET_V_SCALE_MPS = 1.0


def relative_slots(params) -> int:
    """Debris slots of the `relative` observation: env.relative_slots, else env.obs_debris."""
    k = params.env.relative_slots
    return params.env.obs_debris if k is None else k


def obs_dim(params) -> int:
    n = params.env.obs_debris
    if params.env.observation == "paper":
        return 7 + 3 * n
    return GLOBAL_FEATURES + SLOT_FEATURES * relative_slots(params)


def threat_order(d, t_star, miss, horizon_s: float) -> np.ndarray:
    """Slot order per episode: approaching (t* in (0, horizon]) by projected miss, then the
    rest by distance; masked slots (inf distance) last."""
    rest = 1e15 + np.where(np.isfinite(d), d, 1e18)
    key = np.where(approaching(d, t_star, horizon_s), miss, rest)
    return np.argsort(key, axis=1, kind="stable")


@njit(cache=True)
def _slot_kernel(order, rel_r, rel_v, t_star, mask, basis, pos_scale, vel_scale, horizon,
                 slots, speed):
    """Slot features 0-11, 14 and 15 of the `relative` observation (12 and 13, the logs, are
    filled by numpy) and the speed they derive from, for the slots in `order`; masked slots
    are zero. Per slot: rr = B r / pos_scale, rv = B v / vel_scale (B the agent's RTN rows),
    uv = rv / |rv|, um = m / |m| with m = B (r + v t*), tca = min(t*, horizon) / TCA_SCALE_S,
    and the mask bit; speed = |rv| vel_scale."""
    nb, k = order.shape
    for b in range(nb):
        for j in range(k):
            n = order[b, j]
            if not mask[b, n]:
                for f in range(slots.shape[2]):
                    slots[b, j, f] = 0.0
                speed[b, j] = 0.0
                continue
            ts = t_star[b, n]
            x, y, z = rel_r[b, n, 0], rel_r[b, n, 1], rel_r[b, n, 2]
            u, v, w = rel_v[b, n, 0], rel_v[b, n, 1], rel_v[b, n, 2]
            mx, my, mz = x + u * ts, y + v * ts, z + w * ts
            s2 = 0.0
            q2 = 0.0
            for i in range(3):
                e0, e1, e2 = basis[b, i, 0], basis[b, i, 1], basis[b, i, 2]
                # summed (0 + 2) + 1, as numpy's einsum does: the same bits (tested)
                slots[b, j, i] = ((e0 * x + e2 * z) + e1 * y) / pos_scale
                rvi = ((e0 * u + e2 * w) + e1 * v) / vel_scale
                slots[b, j, 3 + i] = rvi
                mvi = (e0 * mx + e2 * mz) + e1 * my
                slots[b, j, 9 + i] = mvi
                s2 = s2 + rvi * rvi
                q2 = q2 + mvi * mvi
            sn = max(np.sqrt(s2), 1e-300)
            qn = max(np.sqrt(q2), 1e-300)
            for i in range(3):
                slots[b, j, 6 + i] = slots[b, j, 3 + i] / sn
                slots[b, j, 9 + i] = slots[b, j, 9 + i] / qn
            speed[b, j] = np.sqrt(s2) * vel_scale
            slots[b, j, 14] = min(ts, horizon) / TCA_SCALE_S
            slots[b, j, 15] = 1.0


# slot features the conjunction gate reads (see _slot_kernel and observe_f64)
F_LOG_MISS, F_TCA, F_MASK = 13, 14, 15
F_UNIT_VEL = slice(6, 9)  # the unit relative velocity in the agent's RTN frame


def top_slot(obs, reader: str) -> np.ndarray:
    """Slot 0's features (the top threat) of each row of a `relative` observation: (n,
    SLOT_FEATURES) for obs (n, obs_dim) or (obs_dim,). ValueError naming `reader` for an
    observation too short to be `relative`."""
    o = np.asarray(obs)
    o = o.reshape(-1, o.shape[-1])
    if o.shape[1] < GLOBAL_FEATURES + SLOT_FEATURES:
        raise ValueError(f"{reader} needs the `relative` observation (>= "
                         f"{GLOBAL_FEATURES + SLOT_FEATURES} features), got {o.shape[1]}")
    return o[:, GLOBAL_FEATURES:GLOBAL_FEATURES + SLOT_FEATURES]


def threat_gate(obs, miss_factor: float) -> np.ndarray:
    """Per observation row, True while the top threat (slot 0 of the `relative`
    observation: the approaching object with the smallest projected miss) approaches
    (time to closest approach > 0) with a projected miss below miss_factor collision radii
    (r_eff). Read from the observation alone, so a policy applying it needs nothing else:
    log-miss feature log10(1 + miss / r_eff) / 3 < log10(1 + miss_factor) / 3. (n,) bool for
    obs (n, obs_dim); (1,) for one observation (obs_dim,)."""
    s = top_slot(obs, "threat_gate")
    limit = np.log10(1.0 + float(miss_factor)) / 3.0
    return (s[:, F_MASK] > 0.5) & (s[:, F_TCA] > 0.0) & (s[:, F_LOG_MISS] < limit)


def threat_tca_s(obs) -> np.ndarray:
    """Per observation row, the top threat's time to closest approach (s) as the `relative`
    observation shows it (slot 0's tca feature x TCA_SCALE_S: capped at
    env.threat_horizon_s; 0 for an empty slot or a receding object). (n,) float64."""
    s = top_slot(obs, "threat_tca_s")
    return np.where(s[:, F_MASK] > 0.5, s[:, F_TCA].astype(np.float64) * TCA_SCALE_S, 0.0)


def threat_direction(obs) -> np.ndarray:
    """Per observation row, the top threat's unit relative velocity in the agent's RTN frame
    (slot 0's features 6-8, renormalised after the float32 cast); zero unless slot 0 holds
    an approaching object (time to closest approach > 0). (n, 3) float64."""
    s = top_slot(obs, "threat_direction")
    u = s[:, F_UNIT_VEL].astype(np.float64)
    n = np.sqrt(np.einsum("ij,ij->i", u, u))[:, None]
    shown = (s[:, F_MASK] > 0.5) & (s[:, F_TCA] > 0.0) & (n[:, 0] > 0.0)
    return np.where(shown[:, None], u / np.where(n > 0, n, 1.0), 0.0)


def observe(core) -> np.ndarray:
    """The policy's observation (B, obs_dim) float32, clipped to +-CLIP."""
    return np.clip(observe_f64(core), -CLIP, CLIP).astype(np.float32)


def observe_f64(core) -> np.ndarray:
    """The observation's features in float64, before the clip and the float32 cast."""
    p = core.params
    B = core.B
    n_obs = p.env.obs_debris
    fuel_frac = core.fuel / np.maximum(core.fuel0, 1e-12)
    if p.env.observation == "paper":
        out = np.zeros((B, 7 + 3 * n_obs))
        out[:, 0:3] = core.agent_r / C.R_GEO_M
        out[:, 3:6] = core.agent_v / V_GEO_MPS
        out[:, 6] = fuel_frac
        deb = np.where(core.mask[..., None], core.observed_debris_r / C.R_GEO_M, 0.0)
        out[:, 7:7 + 3 * core.N] = deb.reshape(B, -1)
        return out

    rel_r, rel_v, d, t_star, miss, _ = core.geometry_full()
    horizon = p.env.threat_horizon_s
    # the shown slots only, most threatening first: features are built for these k
    k = min(relative_slots(p), core.N)
    order = np.ascontiguousarray(threat_order(d, t_star, miss, horizon)[:, :k])
    rows = np.arange(B)[:, None]
    miss_k, mask_k = miss[rows, order], core.mask[rows, order]
    basis = rtn_basis(core.agent_r, core.agent_v)  # (B, 3, 3)
    slots = np.empty((B, k, SLOT_FEATURES))
    speed = np.empty((B, k))
    _slot_kernel(order, rel_r, rel_v, t_star, core.mask, basis, p.env.position_scale_m,
                 p.env.velocity_scale_mps, horizon, slots, speed)
    r_eff = core.r_eff[:, None]
    lmiss = np.log10(1.0 + np.where(np.isfinite(miss_k), miss_k, 1e12) / r_eff) / 3.0
    lspeed = np.log10(1.0 + speed / SPEED_REF_MPS) / 3.0
    slots[..., 12] = np.where(mask_k, lspeed, 0.0)
    slots[..., 13] = np.where(mask_k, lmiss, 0.0)
    out = np.zeros((B, obs_dim(p)))
    out[:, 0] = fuel_frac
    nb = rtn_basis(core.nominal_r, core.nominal_v)
    out[:, 1:4] = np.einsum("bij,bj->bi", nb, core.agent_r - core.nominal_r) / OFFSET_SCALE_M
    out[:, 4:7] = np.einsum("bij,bj->bi", nb, core.agent_v - core.nominal_v) / OFFSET_V_SCALE_MPS
    out[:, GLOBAL_FEATURES:GLOBAL_FEATURES + SLOT_FEATURES * k] = slots.reshape(B, -1)
    return out
