"""Seeded GEO encounter generator.

Episode i of a split depends only on (split seed, i, redraw attempt): a fresh numpy
Generator from `SeedSequence([seed, i, attempt])`, never global state, so adding episodes
never changes earlier ones.

Collision-course debris are built backwards from the encounter: the agent's no-thrust state
at TCA, plus a small miss vector perpendicular to the relative velocity, plus the relative
velocity, propagated back to t = 0 with the simulator's own force model and integrator on
the env's own step grid. The no-action controller therefore really collides.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from datetime import datetime, timedelta

import numpy as np

from satavoid.astro import constants as C
from satavoid.astro import dynamics as D
from satavoid.astro.ephemeris import ephemeris_table
from satavoid.config import Params, resolve_params
from satavoid.scenario.blueprint import Blueprint

SPLITS = ("train", "validation", "eval")


@dataclass(frozen=True)
class Stage:
    """Curriculum overrides applied to the next draws (None keeps the scenario's value)."""

    name: str = "eval"
    collision_probability: float | None = None
    debris_radius_m: float | None = None
    ttc_steps: tuple[int, int] | None = None


def gmst_deg(epoch: datetime) -> float:
    """Greenwich mean sidereal time (IAU 1982 linear term; used only to label the slot)."""
    jd = (epoch - datetime(2000, 1, 1, 12)).total_seconds() / 86400.0
    return (280.46061837 + 360.98564736629 * jd) % 360.0


def _unit(rng: np.random.Generator, n: int) -> np.ndarray:
    x = rng.normal(size=(n, 3))
    # np.linalg.norm(x, axis=1, keepdims=True)'s arithmetic without its overhead (same bits)
    return x / np.sqrt(np.add.reduce(x * x, axis=1, keepdims=True))


def _loguniform(rng: np.random.Generator, lo: float, hi: float, n: int) -> np.ndarray:
    return np.exp(rng.uniform(math.log(lo), math.log(hi), size=n))


def propagate_back(params: Params, r, v, t_from: float, t_to: float, table,
                   fm: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Propagate states (..., 3) backwards from elapsed time t_from to t_to < t_from on the
    env's integration grid (multiples of physics.integration_step_s from t = 0), with the
    core's force model: how a collision course is built back from its TCA."""
    ph = params.physics
    fm = D.force_model_from(ph) if fm is None else fm
    dt = ph.integration_step_s
    grid = ph.ephemeris_grid_s
    r = np.array(r, float)
    v = np.array(v, float)
    if t_to >= t_from:
        raise ValueError("propagate_back goes backwards only (t_to < t_from)")
    # backwards from t_from (off-grid) to the grid node below, then whole steps
    n_full = int(math.floor(t_from / dt + 1e-12))
    frac = t_from - n_full * dt
    if frac > 1e-12:
        r, v = D.propagate(r, v, -frac, 1, table, grid, fm, ph.integrator, t0_s=t_from)
    steps = int(round((n_full * dt - t_to) / dt))
    if steps:
        r, v = D.propagate(r, v, -dt, steps, table, grid, fm, ph.integrator, t0_s=n_full * dt)
    return r, v


def episode_duration_s(params: Params) -> float:
    return params.env.max_steps * params.physics.control_interval_s


class ScenarioGenerator:
    def __init__(self, params: Params | str | None, tle_catalog=None):
        self.params = params = resolve_params(params)
        self.fm = D.force_model_from(params.physics)
        self.tle_catalog = tle_catalog
        if params.scenario.source == "tle" and tle_catalog is None:
            from satavoid.scenario.tle_source import load_geo_catalog

            self.tle_catalog = load_geo_catalog(params)

    # ------------------------------------------------------------------ public
    def split_seed(self, split: str) -> int:
        if split not in SPLITS:
            raise ValueError(f"unknown split {split!r}; expected one of {SPLITS}")
        return getattr(self.params.scenario, split).seed

    def draw(self, seed: int | tuple[int, ...], index: int, stage: Stage | None = None,
             split: str = "train") -> Blueprint:
        """Blueprint number `index` of the stream `seed` (re-drawn if a guarantee fails).

        `seed` is a split seed, or a tuple such as (train seed, env rank) for the per-env
        streams of training; the entropy is (*seed, index, attempt).
        """
        sc = self.params.scenario
        stage = stage or Stage(name=split)
        key = tuple(int(x) for x in (seed if isinstance(seed, tuple) else (seed,)))
        for attempt in range(sc.collision.max_redraws):
            rng = np.random.default_rng(np.random.SeedSequence([*key, int(index), attempt]))
            bp = self._draw_once(rng, key[0], index, stage, split)
            if not sc.collision.guarantee:
                return bp
            from satavoid.env.core import no_action_collides

            if no_action_collides(self.params, [bp])[0]:
                return bp
        raise RuntimeError(
            f"collision.guarantee: no colliding blueprint for (seed {seed}, index {index}) in "
            f"{sc.collision.max_redraws} draws; raise scenario.collision.max_redraws or check "
            "scenario.collision.probability"
        )

    def build_split(self, split: str, episodes: int | None = None, progress: bool = False,
                    stage: Stage | None = None) -> list[Blueprint]:
        n = episodes if episodes is not None else getattr(self.params.scenario, split).episodes
        seed = self.split_seed(split)
        it = range(n)
        if progress:
            from tqdm import tqdm

            it = tqdm(it, desc=f"blueprints[{split}]", unit="ep")
        return [self.draw(seed, i, stage=stage, split=split) for i in it]

    # ------------------------------------------------------------------ internals
    def _propagate(self, r, v, t_from: float, t_to: float, table) -> tuple[np.ndarray, np.ndarray]:
        return propagate_back(self.params, r, v, t_from, t_to, table, self.fm)

    def _agent_at(self, r0, v0, t: float, table):
        ph = self.params.physics
        dt = ph.integration_step_s
        n_full = int(math.floor(t / dt + 1e-12))
        r, v = D.propagate(r0, v0, dt, n_full, table, ph.ephemeris_grid_s, self.fm,
                           ph.integrator)
        frac = t - n_full * dt
        if frac > 1e-12:
            r, v = D.propagate(r, v, frac, 1, table, ph.ephemeris_grid_s, self.fm,
                               ph.integrator, t0_s=n_full * dt)
        return r, v

    def _draw_once(self, rng, seed, index, stage: Stage, split: str) -> Blueprint:
        p = self.params
        sc = p.scenario
        ctrl_s = p.physics.control_interval_s
        if sc.source == "tle":
            epoch = self.tle_catalog.epoch(rng)
        else:
            base = datetime.fromisoformat(sc.epoch_utc)
            epoch = base + timedelta(seconds=int(rng.uniform(0, sc.epoch_spread_days * 86400.0)))
        epoch_isot = epoch.strftime("%Y-%m-%dT%H:%M:%S")
        table = ephemeris_table(epoch_isot, episode_duration_s(p) + ctrl_s,
                                p.physics.ephemeris_grid_s, p.ephemeris())
        radius = stage.debris_radius_m if stage.debris_radius_m is not None else sc.debris_radius_m
        prob = (stage.collision_probability if stage.collision_probability is not None
                else sc.collision.probability)
        r_eff = sc.sat_radius_m + radius + sc.margin_m
        ttc = stage.ttc_steps if stage.ttc_steps is not None else sc.collision.ttc_steps

        # agent: a GEO slot (synthetic) or a real GEO object (TLE)
        n_total = int(rng.integers(sc.n_debris[0], sc.n_debris[1] + 1))
        n_threats = 0
        if rng.random() < prob:
            n_threats = int(rng.integers(sc.collision.n_threats[0], sc.collision.n_threats[1] + 1))
        n_threats = min(n_threats, n_total)

        norad = np.zeros(0, dtype=np.int64)
        if sc.source == "tle":
            r0, v0, lon, bg_r, bg_v, norad = self.tle_catalog.draw(rng, epoch,
                                                                   n_total - n_threats)
        else:
            lon = rng.uniform(*sc.slot_longitude_deg)
            theta = math.radians(lon + gmst_deg(epoch))
            inc = math.radians(rng.uniform(0.0, 0.05))
            vc = math.sqrt(C.MU_EARTH_M3PS2 / C.R_GEO_M)
            r0 = C.R_GEO_M * np.array([math.cos(theta), math.sin(theta), 0.0])
            v0 = vc * np.array([-math.sin(theta) * math.cos(inc),
                                math.cos(theta) * math.cos(inc), math.sin(inc)])
            bg_r = np.zeros((0, 3))
            bg_v = np.zeros((0, 3))

        # threats, built backwards from their encounter
        th_r, th_v, tca, miss, speed = [], [], [], [], []
        for _ in range(n_threats):
            k = int(rng.integers(ttc[0], ttc[1] + 1))
            t_ca = (k - rng.uniform(0.05, 0.95)) * ctrl_s  # inside control step k
            s = float(_loguniform(rng, *sc.relative_speed_mps, 1)[0])
            u = _unit(rng, 1)[0]
            w = _unit(rng, 1)[0]
            w = w - u * (w @ u)
            w /= np.linalg.norm(w)
            m = w * rng.uniform(*sc.collision.miss_fraction) * r_eff
            ra, va = self._agent_at(r0, v0, t_ca, table)
            rd, vd = self._propagate(ra + m, va + s * u, t_ca, 0.0, table)
            th_r.append(rd)
            th_v.append(vd)
            tca.append(t_ca)
            miss.append(m)
            speed.append(s)

        # background objects (not on a collision course by construction)
        n_bg = n_total - n_threats - len(bg_r)
        horizon = episode_duration_s(p)
        clear = sc.background_clearance_m
        rs, vs = [], []
        for _ in range(max(n_bg, 0)):
            d = float(_loguniform(rng, *sc.background_range_m, 1)[0])
            pos = _unit(rng, 1)[0] * d
            s = float(_loguniform(rng, *sc.relative_speed_mps, 1)[0])
            for _try in range(20):
                vel = _unit(rng, 1)[0] * s
                t_star = min(max(-(pos @ vel) / (s * s), 0.0), horizon)
                q = pos + vel * t_star
                if math.sqrt(q.dot(q)) > clear:  # = np.linalg.norm(q), without its overhead
                    break
            rs.append(r0 + pos)
            vs.append(v0 + vel)
        parts_r = [np.asarray(bg_r).reshape(-1, 3)] + ([np.array(rs)] if rs else [])
        parts_v = [np.asarray(bg_v).reshape(-1, 3)] + ([np.array(vs)] if vs else [])
        if th_r:
            parts_r.append(np.array(th_r))
            parts_v.append(np.array(th_v))
        deb_r = np.concatenate(parts_r, axis=0)
        deb_v = np.concatenate(parts_v, axis=0)
        # shuffle so the threat is not always last: the target index records where it went
        perm = rng.permutation(len(deb_r))
        deb_r, deb_v = deb_r[perm], deb_v[perm]
        inv = np.argsort(perm)
        threat_idx = inv[len(deb_r) - n_threats:] if n_threats else np.zeros(0, np.int64)
        norad_full = np.concatenate([norad, np.zeros(len(deb_r) - len(norad), np.int64)])[perm]

        return Blueprint(
            split=split,
            index=int(index),
            seed=int(seed),
            epoch_utc=epoch_isot,
            agent_r_m=r0,
            agent_v_mps=v0,
            agent_mass_kg=sc.agent_mass_kg,
            agent_fuel_kg=sc.agent_fuel_kg,
            debris_r_m=deb_r,
            debris_v_mps=deb_v,
            threat_index=threat_idx,
            threat_tca_s=np.array(tca),
            threat_miss_m=np.array(miss).reshape(-1, 3),
            threat_rel_speed_mps=np.array(speed),
            debris_radius_m=float(radius),
            sat_radius_m=sc.sat_radius_m,
            margin_m=sc.margin_m,
            stage=stage.name,
            source=sc.source,
            slot_longitude_deg=float(lon),
            debris_norad=norad_full,
        )
