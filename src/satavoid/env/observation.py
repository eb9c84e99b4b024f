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


def observe(core) -> np.ndarray:
    p = core.params
    B = core.B
    n_obs = p.env.obs_debris
    fuel_frac = core.fuel / np.maximum(core.fuel0, 1e-12)
    if p.env.observation == "paper":
        out = np.zeros((B, 7 + 3 * n_obs))
        out[:, 0:3] = core.agent_r / C.R_GEO_M
        out[:, 3:6] = core.agent_v / V_GEO_MPS
        out[:, 6] = fuel_frac
        deb = np.where(core.mask[..., None], core.debris_r / C.R_GEO_M, 0.0)
        out[:, 7:7 + 3 * core.N] = deb.reshape(B, -1)
        return np.clip(out, -CLIP, CLIP).astype(np.float32)

    rel_r, rel_v, d, t_star, miss, _ = core.geometry_full()
    horizon = p.env.threat_horizon_s
    # the shown slots only, most threatening first: features are built for these k
    k = min(relative_slots(p), core.N)
    order = threat_order(d, t_star, miss, horizon)[:, :k]

    def pick(x):
        return np.take_along_axis(x, order if x.ndim == 2 else order[..., None], axis=1)

    rel_r, rel_v, t_star, miss, mask = map(pick, (rel_r, rel_v, t_star, miss, core.mask))
    basis = rtn_basis(core.agent_r, core.agent_v)  # (B, 3, 3)
    rr = np.einsum("bij,bnj->bni", basis, rel_r) / p.env.position_scale_m
    rv = np.einsum("bij,bnj->bni", basis, rel_v) / p.env.velocity_scale_mps
    r_eff = core.r_eff[:, None]
    lmiss = np.log10(1.0 + np.where(np.isfinite(miss), miss, 1e12) / r_eff) / 3.0
    tca = np.minimum(t_star, horizon) / TCA_SCALE_S
    speed = np.linalg.norm(rv, axis=-1) * p.env.velocity_scale_mps
    lspeed = np.log10(1.0 + speed / SPEED_REF_MPS) / 3.0
    uv = rv / np.maximum(np.linalg.norm(rv, axis=-1, keepdims=True), 1e-300)
    mv = np.einsum("bij,bnj->bni", basis, rel_r + rel_v * t_star[..., None])
    um = mv / np.maximum(np.linalg.norm(mv, axis=-1, keepdims=True), 1e-300)
    slots = np.concatenate(
        [rr, rv, uv, um, lspeed[..., None], lmiss[..., None], tca[..., None],
         mask[..., None].astype(float)],
        axis=-1,
    )
    slots = np.where(mask[..., None], slots, 0.0)
    out = np.zeros((B, obs_dim(p)))
    out[:, 0] = fuel_frac
    nb = rtn_basis(core.nominal_r, core.nominal_v)
    out[:, 1:4] = np.einsum("bij,bj->bi", nb, core.agent_r - core.nominal_r) / OFFSET_SCALE_M
    out[:, 4:7] = np.einsum("bij,bj->bi", nb, core.agent_v - core.nominal_v) / OFFSET_V_SCALE_MPS
    out[:, GLOBAL_FEATURES:GLOBAL_FEATURES + SLOT_FEATURES * k] = slots.reshape(B, -1)
    return np.clip(out, -CLIP, CLIP).astype(np.float32)
