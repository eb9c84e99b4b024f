"""Learned-controller environment of the operational profile (docs/operational.md,
"Environment for learned controllers").

An episode is one event (`scenario.generate`): a decision at every CDM k = 0 .. K-1, the
action a burn at t_k in the agent's RTN frame (R, T, N of its state at t_k), the episode
ends after the decision on the final CDM. `OperationalCore` steps B events at once;
`OperationalEnv` (gymnasium) and `OperationalVecEnv` (SB3) are thin front-ends over it.

Linear model (training speed): a burn dv at t_k moves the agent's TCA position by
G_k dv (G_k = `Events.stm_rv`, the validated STM), so every CDM's miss becomes
r_rel - sum_j G_j dv_j (the relative velocity change of cm/s burns is neglected); the
end-of-episode box offset is predicted with the Clohessy-Wiltshire (HCW) map from t_k to
the episode end (mean motion = the sidereal rate; dlon = dT / r, dlat = dN / r). The
outcome check `OperationalCore.final_check` flies the recorded burns with the nonlinear
core (`evaluate.fly`) and recomputes pc_final, the true miss and the box exactly as
`evaluate.evaluate_chunk` does.

Action: a in [-1, 1]^3 (clipped per component), burn = dv_max_mps * a in RTN; a burn of
|a|_2 < deadband is no burn (the thruster's minimum impulse bit: 0.005 * 2 mm/s = 10 um/s,
0.03 N s on 3 t). A burn larger than the fuel left is scaled down to it (rocket equation).

Observation: see `FEATURES` (latest CDM only, plus what the agent did so far).
Reward: see `satavoid.config.OperationalEnvConfig` and `OperationalCore.step`.

Several threats (`operational.n_threats`): the observation keeps its 21 features and
describes the top threat, the active threat with the highest current Pc (latest CDM, burns
so far; ties: the lowest slot): its in-plane miss, covariance, speed, shift and burn
effects in its own encounter plane; `log_pc` is the combined Pc 1 - prod(1 - Pc_i) of all
threats. The reward's risk and missed terms use the combined final Pc, the collision term
any threat's linear true miss. With one threat all of this is the one-threat env, bit for
bit.
"""

from __future__ import annotations

from typing import NamedTuple

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from satavoid.astro import constants as AC
from satavoid.astro import dynamics as D
from satavoid.config import OperationalEnvConfig, validate_section
from satavoid.env.vec_env import SatAvoidVecEnv
from satavoid.operational import evaluate as E
from satavoid.operational import scenario as S
from satavoid.risk.pc import pc_foster

CLIP = 10.0
LOG10_PC_MIN = -12.0  # log10 Pc is clipped to [LOG10_PC_MIN, 0]

# (name, definition); the observation vector is in this order (float32, clipped +-CLIP).
# Plane axes (x, y): per event, fixed over the episode: normal to the relative velocity at
# TCA, x along the agent's radial direction projected (scenario.plane_axes). "miss" is the
# latest CDM's miss vector (threat - agent) shifted by the burns made so far (linear model).
FEATURES = (
    ("miss_x", "asinh(mu_x / sigma_x): in-plane miss over the in-plane 1-sigma"),
    ("miss_y", "asinh(mu_y / sigma_y)"),
    ("log_sigma_x", "log10(sigma_x / 100 m): latest combined in-plane 1-sigma"),
    ("log_sigma_y", "log10(sigma_y / 100 m)"),
    ("rho_xy", "in-plane correlation coefficient (orientation), in [-1, 1]"),
    ("log_pc", "(clip(log10 Pc, -12, 0) + 6) / 6: latest CDM's combined Pc with the burns "
     "so far"),
    ("time_to_tca", "(TCA - t_k) / warning, in (0, 1]"),
    ("fuel_left", "1 - fuel used / fuel_budget_kg"),
    ("box_lon", "predicted end longitude offset (HCW) / box_half_width_deg"),
    ("box_lat", "predicted end latitude offset (HCW) / box_half_width_deg"),
    ("log_speed", "log10(top threat's relative speed at TCA / 1 m/s) / 3"),
    ("shift_x", "asinh(s_x / sigma_x): in-plane miss change made by the burns so far"),
    ("shift_y", "asinh(s_y / sigma_y)"),
    ("dv_used", "delta-v so far / dv_max_mps"),
    ("manoeuvres", "burns so far / K"),
    ("eff_rx", "asinh(A_xR dv_max / sigma_x): in-plane shift of a full R burn now"),
    ("eff_ry", "asinh(A_yR dv_max / sigma_y)"),
    ("eff_tx", "asinh(A_xT dv_max / sigma_x): full T burn"),
    ("eff_ty", "asinh(A_yT dv_max / sigma_y)"),
    ("eff_nx", "asinh(A_xN dv_max / sigma_x): full N burn"),
    ("eff_ny", "asinh(A_yN dv_max / sigma_y)"),
)
OBS_DIM = len(FEATURES)
# with operational.env.history_features: three more, appended. "fused" is every CDM so far
# combined (inverse-covariance weighted: the CDM errors are independent, scenario step 4),
# the best estimate of the true miss, so of where the final CDM's miss will be
HISTORY_FEATURES = (
    ("fused_x", "asinh(m_x / sigma_x): in-plane fused miss (burns so far) over the latest "
     "in-plane 1-sigma"),
    ("fused_y", "asinh(m_y / sigma_y)"),
    ("log_pc_fused", "(clip(log10 Pc, -12, 0) + 6) / 6: combined Pc of the fused misses "
     "(burns so far) with the latest CDM's covariances"),
)


# The env / reward coefficients are `operational.env` of the params; their one definition
# (fields, defaults, ranges, what each does) is `satavoid.config.OperationalEnvConfig`.
OperationalEnvParams = OperationalEnvConfig


def env_params(params, **over) -> OperationalEnvParams:
    """`params.operational.env` (the config's defaults when the params carry none); `over`
    replaces fields, validated as a params file is: ConfigError naming
    operational.env.<key> for a bad value or an unknown key."""
    base = getattr(params.operational, "env", None)
    ep = OperationalEnvConfig() if base is None else base
    if not over:
        return ep
    return validate_section(OperationalEnvConfig, {**ep.model_dump(), **over},
                            "operational.env")


def features(ep: OperationalEnvParams | None = None) -> tuple:
    """The observation's (name, definition) pairs under env params `ep` (default: FEATURES)."""
    return FEATURES + (HISTORY_FEATURES if ep is not None and ep.history_features else ())


# --------------------------------------------------------------------------- events
class EventSource:
    """Events of stream `seed`: position j is `scenario.generate` of event j (or j mod
    pool_events) with operational.seed = seed; generated in blocks of chunk_events."""

    def __init__(self, cfg, seed: int, pool_events: int | None = None, fm=None):
        self.cfg = cfg.model_copy(update={"seed": int(seed)})
        self.pool = pool_events
        self.fm = fm
        self._cache: dict[int, S.Events] = {}

    def get(self, positions) -> list[tuple[S.Events, int]]:
        """(events block, column) for each position."""
        c = self.cfg.chunk_events
        out = []
        for p in np.asarray(positions, np.int64).tolist():
            j = p % self.pool if self.pool else p
            blk = j // c
            if blk not in self._cache:
                if len(self._cache) >= 2:
                    self._cache.pop(next(iter(self._cache)))
                hi = (blk + 1) * c if not self.pool else min((blk + 1) * c, self.pool)
                self._cache[blk] = S.generate(self.cfg, np.arange(blk * c, hi), self.fm)
            out.append((self._cache[blk], j - blk * c))
        return out


def hcw_rv(tau_s, n_rps) -> np.ndarray:
    """Clohessy-Wiltshire position response (..., 3, 3) in RTN to an RTN velocity kick
    tau_s (...,) earlier (circular reference orbit of mean motion n_rps)."""
    nt = n_rps * np.asarray(tau_s, float)
    s, c = np.sin(nt), np.cos(nt)
    m = np.zeros(nt.shape + (3, 3))
    m[..., 0, 0] = s / n_rps
    m[..., 0, 1] = 2.0 * (1.0 - c) / n_rps
    m[..., 1, 0] = 2.0 * (c - 1.0) / n_rps
    m[..., 1, 1] = 4.0 * s / n_rps - 3.0 * tau_s
    m[..., 2, 2] = s / n_rps
    return m


class Outcome(NamedTuple):
    pc_final: np.ndarray  # (B,)
    collision: np.ndarray  # (B,) bool
    miss_true_m: np.ndarray
    box_violation: np.ndarray
    dlon_deg: np.ndarray
    dlat_deg: np.ndarray
    dv_mps: np.ndarray
    fuel_kg: np.ndarray
    shift_m: np.ndarray  # (B, 3) flown change of the agent's TCA position (ECI)


class CoreStep(NamedTuple):
    reward: np.ndarray  # (B,)
    components: dict  # each (B,)
    done: np.ndarray  # (B,) bool (True on the final decision)
    dv_rtn_mps: np.ndarray  # (B, 3) burn made


class OperationalCore:
    """B operational episodes stepped together; per row an event and its decision k."""

    def __init__(self, params, n: int, ep: OperationalEnvParams | None = None):
        self.cfg = params.operational
        self.ep = ep or env_params(params)
        self.n = int(n)
        self.tl = S.timeline(self.cfg)
        K = self.K = self.tl.n_cdm
        thr = self.cfg.thrusters[self.cfg.thruster]
        self.ve_mps = thr.isp_s * AC.G0_MPS2
        self.n_rps = 2.0 * np.pi / AC.SIDEREAL_DAY_S
        B = self.n
        M = self.M = int(self.cfg.n_threats[1])  # threat slots
        z = np.zeros
        self.r_rel = z((B, M, K, 3))
        self.v_rel = z((B, M, 3))
        self.cov = z((B, M, K, 3, 3))
        self.active = np.zeros((B, M), bool)
        self.stm = z((B, K, 3, 3))
        self.basis = z((B, K, 3, 3))  # agent RTN rows at t_k
        self.e2 = z((B, M, 2, 3))  # per threat
        self.r_true_rel = z((B, M, 3))  # true relative position at TCA (no manoeuvre)
        self.r_end = np.full(B, S.geosynchronous_radius_m())
        self.speed = np.ones((B, M))
        self.k = z(B, np.int64)
        self.shift = z((B, 3))  # agent TCA position change (ECI), linear
        self.box_rtn = z((B, 3))  # end position change (RTN at the end), HCW
        self.mass = z(B)
        self.dv_sum = z(B)
        self.n_man = z(B, np.int64)
        self.burns = z((B, K, 3))  # ECI burns made
        self.info = z((B, M, 3, 3))  # sum over the CDMs so far of C_k^-1 (history features)
        self.info_r = z((B, M, 3))  # sum of C_k^-1 r_k
        self.src: list = [None] * B
        tau = self.tl.t_end_s - self.tl.t_cdm_s
        self.hcw_end = hcw_rv(tau, self.n_rps)  # (K, 3, 3)

    # ------------------------------------------------------------------ loading
    def load(self, rows, events: list[tuple[S.Events, int]], k0: int = 0) -> None:
        """Start episodes on `rows`: event (block, column) each, at CDM k0 (the CDMs before
        it received, no burn made)."""
        rows = np.asarray(rows, np.int64)
        if not 0 <= k0 < self.K:
            raise ValueError(f"start CDM k0 must be in [0, {self.K - 1}], got {k0}")
        for r, (ev, c) in zip(rows.tolist(), events):
            if ev.n_slots != self.M:
                raise ValueError(f"event block has {ev.n_slots} threat slots, the core "
                                 f"{self.M} (operational.n_threats)")
            self.r_rel[r] = ev.r_rel[c]
            self.v_rel[r] = ev.v_rel[c]
            self.cov[r] = ev.cov[c]
            self.active[r] = ev.active[c]
            self.stm[r] = ev.stm_rv[c]
            self.basis[r] = D.rtn_basis(ev.agent_r_cdm[c], ev.agent_v_cdm[c])
            b = D.rtn_basis(ev.agent_r_tca[c], ev.agent_v_tca[c])
            m = self.M
            self.e2[r] = S.plane_axes(ev.v_rel[c], np.broadcast_to(b[0], (m, 3)),
                                      np.broadcast_to(b[2], (m, 3)))
            self.r_true_rel[r] = ev.threat_r_tca[c] - ev.agent_r_tca[c]
            self.speed[r] = ev.speed_mps[c]
            self.src[r] = (ev, c)
        self.k[rows] = k0
        self.shift[rows] = 0.0
        self.box_rtn[rows] = 0.0
        self.mass[rows] = self.cfg.mass_kg
        self.dv_sum[rows] = 0.0
        self.n_man[rows] = 0
        self.burns[rows] = 0.0
        self.info[rows] = 0.0
        self.info_r[rows] = 0.0
        if self.ep.history_features:
            for k in range(k0 + 1):
                self._fuse(rows, k)

    def _fuse(self, rows, k: int) -> None:
        """Add CDM k of `rows` to their fused-history sums (active threat slots)."""
        cov = self.cov[rows, :, k]
        act = self.active[rows]
        cov = np.where(act[..., None, None], cov, np.eye(3))
        inv = np.linalg.inv(cov)
        inv = np.where(act[..., None, None], inv, 0.0)
        self.info[rows] += inv
        self.info_r[rows] += np.einsum("bmij,bmj->bmi", inv, self.r_rel[rows, :, k])

    def fused_r_rel(self) -> np.ndarray:
        """(B, M, 3) fused relative position at TCA of every threat (the CDMs so far,
        inverse-covariance weighted; no burn); inactive slots: the latest CDM's."""
        act = self.active
        info = np.where(act[..., None, None], self.info, np.eye(3))
        r = np.linalg.solve(info, self.info_r[..., None])[..., 0]
        return np.where(act[..., None], r, self._at_threat(self.r_rel))

    # ------------------------------------------------------------------ linear model
    def _at(self, x, k=None):
        k = self.k if k is None else k
        return x[np.arange(self.n), np.minimum(k, self.K - 1)]

    def _at_threat(self, x, k=None):
        """x (B, M, K, ...) at CDM k (default: the current one) -> (B, M, ...)."""
        k = self.k if k is None else k
        return x[np.arange(self.n), :, np.minimum(k, self.K - 1)]

    def pc_threats_now(self, k=None, shift=None, r_rel=None) -> np.ndarray:
        """(B, M) Pc of each threat's CDM k (default: the current one) with the burns so
        far (linear; 0 for inactive slots). shift: another agent TCA shift (B, 3) than the
        burns'; r_rel: other relative positions (B, M, 3) than CDM k's (its covariance)."""
        B, M = self.n, self.M
        shift = self.shift if shift is None else shift
        r = (self._at_threat(self.r_rel, k) if r_rel is None else r_rel) - shift[:, None]
        pc = pc_foster(r.reshape(-1, 3), self.v_rel.reshape(-1, 3),
                       self._at_threat(self.cov, k).reshape(-1, 3, 3),
                       self.cfg.hbr_m).reshape(B, M)
        return np.where(self.active, pc, 0.0)

    def pc_now(self, k=None, shift=None) -> np.ndarray:
        """Combined Pc of CDM k (default: the current one) with the burns so far (linear;
        shift: as `pc_threats_now`)."""
        return S.combined_pc(self.pc_threats_now(k, shift), axis=1)

    def top_threat(self) -> np.ndarray:
        """(B,) slot of the active threat with the highest current Pc (ties: lowest)."""
        return np.argmax(self.pc_threats_now(), axis=1)

    def box_offset_deg(self) -> np.ndarray:
        """(B, 2) predicted end (lon, lat) offset, deg (HCW)."""
        return np.degrees(self.box_rtn[:, 1:] / self.r_end[:, None])

    def observe(self) -> np.ndarray:
        rows = np.arange(self.n)
        pcs = self.pc_threats_now()  # once: the top threat's and the combined Pc
        top = np.argmax(pcs, axis=1)  # as top_threat()
        kk = np.minimum(self.k, self.K - 1)
        e2 = self.e2[rows, top]
        cov = self.cov[rows, top, kk]
        p = e2 @ cov @ np.swapaxes(e2, -1, -2)
        sx, sy = np.sqrt(p[:, 0, 0]), np.sqrt(p[:, 1, 1])
        sig = np.stack([sx, sy], 1)
        mu = np.einsum("bij,bj->bi", e2, self.r_rel[rows, top, kk] - self.shift)
        sh = np.einsum("bij,bj->bi", e2, self.shift)
        lp = np.clip(np.log10(np.maximum(S.combined_pc(pcs, axis=1), 1e-300)), LOG10_PC_MIN,
                     0.0)
        t_to = (self.tl.t_tca_s - self.tl.t_cdm_s[np.minimum(self.k, self.K - 1)])
        # in-plane shift per full burn along R, T, N: -E G B^T dv_max
        a = -e2 @ self._at(self.stm) @ np.swapaxes(self._at(self.basis), -1, -2)
        eff = np.arcsinh(a * self.ep.dv_max_mps / sig[:, :, None])  # (B, 2, 3)
        fuel = self.cfg.mass_kg - self.mass
        obs = np.column_stack([
            np.arcsinh(mu / sig), np.log10(sig / 100.0), p[:, 0, 1] / (sx * sy),
            (lp + 6.0) / 6.0, t_to / self.tl.t_tca_s, 1.0 - fuel / self.ep.fuel_budget_kg,
            self.box_offset_deg() / self.cfg.box_half_width_deg,
            np.log10(self.speed[rows, top]) / 3.0, np.arcsinh(sh / sig),
            self.dv_sum / self.ep.dv_max_mps,
            self.n_man / self.K, np.swapaxes(eff, 1, 2).reshape(self.n, 6)])
        if self.ep.history_features:
            rf = self.fused_r_rel()
            mf = np.einsum("bij,bj->bi", e2, rf[rows, top] - self.shift)
            pf = S.combined_pc(self.pc_threats_now(r_rel=rf), axis=1)
            lpf = np.clip(np.log10(np.maximum(pf, 1e-300)), LOG10_PC_MIN, 0.0)
            obs = np.column_stack([obs, np.arcsinh(mf / sig), (lpf + 6.0) / 6.0])
        return np.clip(np.nan_to_num(obs, nan=0.0), -CLIP, CLIP).astype(np.float32)

    def burn_of_action(self, action) -> np.ndarray:
        """(B, 3) RTN burn (m/s) of actions (B, 3): clip, deadband, scale, fuel cut."""
        a = np.clip(np.asarray(action, float).reshape(self.n, 3), -1.0, 1.0)
        a = np.where((np.linalg.norm(a, axis=1) < self.ep.deadband)[:, None], 0.0, a)
        return self.fuel_cut(a * self.ep.dv_max_mps)

    def fuel_cut(self, dv) -> np.ndarray:
        """RTN burns dv (B, 3), each scaled down to the delta-v the fuel left allows."""
        left = self.ep.fuel_budget_kg - (self.cfg.mass_kg - self.mass)
        m_dry = np.maximum(self.mass - np.maximum(left, 0.0), 1e-300)
        dv_left = self.ve_mps * np.log(self.mass / m_dry)
        mag = np.linalg.norm(dv, axis=1)
        cut = np.where(mag > dv_left, dv_left / np.maximum(mag, 1e-300), 1.0)
        return dv * cut[:, None]

    def step(self, action) -> CoreStep:
        """One decision for every row (all rows must be running: k < K): actions (B, 3)."""
        return self.step_burn(self.burn_of_action(action))

    def step_burn(self, dv_rtn) -> CoreStep:
        """One decision for every row: RTN burns dv_rtn (B, 3) at the current CDM time
        (already fuel-cut: `burn_of_action`, `fuel_cut`)."""
        if (self.k >= self.K).any():
            raise RuntimeError("OperationalCore.step on a finished episode: load() it first")
        ep, cfg = self.ep, self.cfg
        dv_rtn = np.asarray(dv_rtn, float).reshape(self.n, 3)
        bk = self._at(self.basis)
        dv = np.einsum("bji,bj->bi", bk, dv_rtn)  # RTN -> ECI
        mag = np.linalg.norm(dv_rtn, axis=1)
        fired = mag > 0
        rows = np.arange(self.n)
        self.burns[rows, self.k] = dv
        self.shift += np.einsum("bij,bj->bi", self._at(self.stm), dv)
        self.box_rtn += np.einsum("bij,bj->bi", self.hcw_end[self.k], dv_rtn)
        self.mass *= np.exp(-mag / self.ve_mps)
        self.dv_sum += mag
        self.n_man += fired
        comp = {"dv_cost": -ep.w_dv_per_cmps * 100.0 * mag,
                "manoeuvre_cost": -ep.w_manoeuvre * fired}
        done = self.k == self.K - 1
        z = np.zeros(self.n)
        risk, missed, coll, box = z.copy(), z.copy(), z.copy(), z.copy()
        if done.any():
            pcf = self.pc_now(np.full(self.n, self.K - 1))
            lp = np.clip(np.log10(np.maximum(pcf, 1e-300)), ep.risk_log10_floor, 0.0)
            risk = np.where(done, -ep.w_risk * (lp - ep.risk_log10_floor), 0.0)
            missed = np.where(done, -ep.w_missed * (pcf > cfg.pc_threshold), 0.0)
            coll = np.where(done, -ep.w_collision * (self.true_miss_m() < cfg.hbr_m), 0.0)
            off = np.abs(self.box_offset_deg()).max(axis=1)
            box = np.where(done, -ep.w_box * (off > cfg.box_half_width_deg), 0.0)
        comp.update(risk_cost=risk, missed_cost=missed, collision_cost=coll, box_cost=box)
        if ep.w_unnecessary > 0:
            unn = np.zeros(self.n)
            if done.any():
                pc0 = self.pc_now(np.full(self.n, self.K - 1), shift=np.zeros((self.n, 3)))
                unn = (done & (self.n_man > 0) & (pc0 < cfg.pc_threshold)).astype(float)
            comp["unnecessary_cost"] = -ep.w_unnecessary * unn
        self.k += 1
        if ep.history_features:
            go = np.flatnonzero(self.k < self.K)
            for k in np.unique(self.k[go]):
                self._fuse(go[self.k[go] == k], int(k))
        return CoreStep(sum(comp.values()), comp, done, dv_rtn)

    def true_miss_m(self) -> np.ndarray:
        """Linear true miss: the true TCA relative position with the burn shift, projected
        normal to the relative velocity (straight-line closest approach); the closest of
        the active threats."""
        r = self.r_true_rel - self.shift[:, None]
        u = self.v_rel / np.linalg.norm(self.v_rel, axis=-1, keepdims=True)
        d = np.linalg.norm(r - np.sum(r * u, -1, keepdims=True) * u, axis=-1)
        return np.where(self.active, d, np.inf).min(axis=1)

    def pc_final_linear(self) -> np.ndarray:
        return self.pc_now(np.full(self.n, self.K - 1))

    # ------------------------------------------------------------------ nonlinear check
    def final_check(self, fm=None) -> Outcome:
        """Outcome of the burns made so far on every row with the nonlinear core."""
        groups: dict[int, list] = {}
        for r, s in enumerate(self.src):
            if s is None:
                raise RuntimeError(f"final_check: row {r} has no event loaded")
            groups.setdefault(id(s[0]), [s[0], [], []])
            groups[id(s[0])][1].append(r)
            groups[id(s[0])][2].append(s[1])
        out = {f: np.zeros(self.n) for f in Outcome._fields}
        out["shift_m"] = np.zeros((self.n, 3))
        for ev, rows, cols in groups.values():
            sub = E._subset(ev, np.asarray(cols))
            o = nonlinear_outcome(sub, self.burns[rows], self.cfg, fm)
            for f in Outcome._fields:
                out[f][rows] = getattr(o, f)
        return Outcome(**{f: out[f].astype(bool) if f in ("collision", "box_violation")
                          else out[f] for f in Outcome._fields})


def nonlinear_outcome(ev, dv, cfg, fm=None) -> Outcome:
    """Burns dv (n, K, 3) ECI at the CDM times of events `ev`, flown with `evaluate.fly`;
    pc_final, collision and box as `evaluate.evaluate_chunk` computes them."""
    n, K = dv.shape[:2]
    # fly on a copy: evaluate.fly advances ev.agent_r_cdm[:, k0] in place when that slice
    # is contiguous (scenario.generate's swapaxes layout), which corrupts the events
    base = E.fly(E._subset(ev, np.arange(n)), np.zeros((n, K, 3)), cfg, fm)
    mag = np.linalg.norm(dv, axis=-1)
    rows = np.flatnonzero((mag > 0).any(axis=1))
    flown = {k: np.array(v, copy=True) for k, v in base.items()}
    if len(rows):
        o = E.fly(E._subset(ev, rows), dv[rows], cfg, fm)
        for k in flown:
            flown[k][rows] = o[k]
    shift = flown["r_tca"] - base["r_tca"]
    pcf = E.flown_pc_final(ev, shift, flown["v_tca"], cfg.hbr_m)
    lon0, lat0 = E._lonlat_deg(base["r_end"])
    lon, lat = E._lonlat_deg(flown["r_end"])
    dlon = (lon - lon0 + 180.0) % 360.0 - 180.0
    dlat = lat - lat0
    box = (np.abs(dlon) > cfg.box_half_width_deg) | (np.abs(dlat) > cfg.box_half_width_deg)
    return Outcome(pcf, flown["miss_true_m"] < cfg.hbr_m, flown["miss_true_m"], box, dlon,
                   dlat, mag.sum(axis=1), flown["fuel_kg"], shift)


def _box(n):
    return spaces.Box(-CLIP, CLIP, shape=(n,), dtype=np.float32)


# --------------------------------------------------------------------------- gymnasium
class OperationalEnv(gym.Env):
    """One operational event per episode (K decisions). reset(seed=s): stream s from
    position 0; unseeded: the next position of the current stream (default
    operational.env.seed); options={"index": i}: position i."""

    metadata = {"render_modes": []}

    def __init__(self, params=None, ep: OperationalEnvParams | None = None, fm=None):
        super().__init__()
        from satavoid.config import resolve_params

        self.params = resolve_params(params)
        self.ep = ep or env_params(self.params)
        self.core = OperationalCore(self.params, 1, self.ep)
        self.observation_space = _box(len(features(self.ep)))
        self.action_space = spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
        self._fm = fm
        self._src = EventSource(self.params.operational, self.ep.seed, self.ep.pool_events, fm)
        self._pos = 0
        self._ret = 0.0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        options = options or {}
        bad = [k for k in options if k != "index"]
        if bad:
            raise ValueError(f"unknown reset option(s) {bad}; OperationalEnv.reset takes: index")
        if seed is not None:
            self._src = EventSource(self.params.operational, seed, self.ep.pool_events,
                                    self._fm)
            self._pos = 0
        if "index" in options:
            self._pos = int(options["index"])
        self.core.load([0], self._src.get([self._pos]))
        ev, c = self.core.src[0]
        self._pos += 1
        return self.core.observe()[0], {"event": int(ev.index[c]), "stream": self._src.cfg.seed}

    def step(self, action):
        a = np.asarray(action, dtype=float)
        if a.shape != (3,):
            raise ValueError(f"action must have shape (3,), got {a.shape}")
        if self.core.k[0] >= self.core.K:
            raise RuntimeError("step() after the episode ended; call reset()")
        res = self.core.step(a[None])
        info = {k: float(v[0]) for k, v in res.components.items()}
        info["dv_mps"] = float(np.linalg.norm(res.dv_rtn_mps[0]))
        if res.done[0]:
            info.update(pc_final_linear=float(self.core.pc_final_linear()[0]),
                        dv_total_mps=float(self.core.dv_sum[0]),
                        manoeuvres=int(self.core.n_man[0]))
        obs = self.core.observe()[0]
        return obs, float(res.reward[0]), bool(res.done[0]), False, info


# --------------------------------------------------------------------------- SB3
class OperationalVecEnv(VecEnv):
    """n_envs operational episodes stepped by one OperationalCore. All envs of a round start
    at the same CDM, so they end together; fresh round m plays positions m * n_envs + i
    (i = rank) of stream `seed` (default operational.env.seed) from CDM 0.

    Late starts (operational.env.late_start_fraction > 0, training): before each round after
    the first, a draw of the stream `rng([seed, 7, round])` decides whether it is a replay
    round instead: a CDM k0 among the last late_start_cdms, and n_envs events drawn (with
    replacement when fewer) from those of the last LATE_POOL_ROUNDS fresh rounds whose
    no-burn Pc at CDM k0 is above operational.pc_threshold, flown from k0 with no burn
    made. k0's Pc is what the agent observes at k0, so this oversamples states, not
    outcomes. No such event: a fresh round."""

    LATE_POOL_ROUNDS = 8

    def __init__(self, params, n_envs: int, seed: int | None = None,
                 ep: OperationalEnvParams | None = None, fm=None):
        from satavoid.config import resolve_params

        self.params = resolve_params(params)
        self.ep = ep or env_params(self.params)
        self.core = OperationalCore(self.params, n_envs, self.ep)
        self._fm = fm
        self._seed = int(self.ep.seed if seed is None else seed)
        self._src = EventSource(self.params.operational, self._seed, self.ep.pool_events, fm)
        self._round = 0
        self._loads = 0  # rounds started (fresh and replay)
        self._k0 = 0
        self._ret = np.zeros(n_envs)
        self._actions = np.zeros((n_envs, 3))
        self.render_mode = None
        if self.ep.late_start_cdms > self.core.K:
            raise ValueError(f"operational.env.late_start_cdms ({self.ep.late_start_cdms}) "
                             f"exceeds the CDMs per event ({self.core.K})")
        super().__init__(n_envs, _box(len(features(self.ep))),
                         spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32))

    def _replay(self) -> tuple[np.ndarray, int] | None:
        """(positions, k0) of a replay round, or None for a fresh one."""
        ep, n, K = self.ep, self.num_envs, self.core.K
        if ep.late_start_fraction <= 0 or self._round == 0:
            return None
        g = np.random.default_rng([self._seed, 7, self._loads])
        if g.random() >= ep.late_start_fraction:
            return None
        k0 = K - 1 - int(g.integers(ep.late_start_cdms))
        lo = max(0, self._round - self.LATE_POOL_ROUNDS) * n
        pos = np.arange(lo, self._round * n)
        pc = np.array([ev.pc[c, k0] for ev, c in self._src.get(pos)])
        hot = pos[pc > self.params.operational.pc_threshold]
        if not len(hot):
            return None
        return g.choice(hot, n, replace=len(hot) < n), k0

    def _load(self):
        n = self.num_envs
        rep = self._replay()
        if rep is None:
            pos, self._k0 = self._round * n + np.arange(n), 0
            self._round += 1
        else:
            pos, self._k0 = rep
        self.core.load(np.arange(n), self._src.get(pos), self._k0)
        self._loads += 1
        self._ret[:] = 0.0

    def seed(self, seed=None):
        if seed is not None:
            self._seed = int(seed)
            self._src = EventSource(self.params.operational, self._seed, self.ep.pool_events,
                                    self._fm)
            self._round = self._loads = 0
        return [self._seed] * self.num_envs

    def reset(self):
        self._load()
        return self.core.observe()

    def step_async(self, actions) -> None:
        self._actions = np.asarray(actions)

    def _burn(self, actions) -> np.ndarray:
        """RTN burns (n_envs, 3) of the actions (a front-end with other actions overrides
        this and action_space)."""
        return self.core.burn_of_action(actions)

    def step_wait(self):
        res = self.core.step_burn(self._burn(self._actions))
        self._ret += res.reward
        obs = self.core.observe()
        infos = [{k: float(v[i]) for k, v in res.components.items()}
                 for i in range(self.num_envs)]
        done = res.done.copy()
        if done.all():
            pcf = self.core.pc_final_linear()
            for i in range(self.num_envs):
                infos[i].update(terminal_observation=obs[i], pc_final_linear=float(pcf[i]),
                                dv_total_mps=float(self.core.dv_sum[i]),
                                episode={"r": float(self._ret[i]),
                                         "l": self.core.K - self._k0})
                infos[i]["TimeLimit.truncated"] = False
            self._load()
            obs = self.core.observe()
        return obs, res.reward.astype(np.float32), done, infos

    # one batched env in one process: the same attribute / method plumbing as the paper
    # profile's SatAvoidVecEnv (every "sub-env" is this object)
    close = SatAvoidVecEnv.close
    get_attr = SatAvoidVecEnv.get_attr
    set_attr = SatAvoidVecEnv.set_attr
    env_method = SatAvoidVecEnv.env_method
    env_is_wrapped = SatAvoidVecEnv.env_is_wrapped
    _indices = SatAvoidVecEnv._indices
