"""`satavoid replay-cdm FILE`: an operator's conjunction data message, every controller on it.

A CCSDS CDM (508.0-B-1, KVN or XML, `satavoid.risk.cdm`) gives both objects' states and
RTN covariances at the time of closest approach (TCA). `cdm_to_blueprint` turns it into a
one-debris episode: OBJECT1 is the agent (the operator's satellite), OBJECT2 the threat.
The TCA is placed `lead_steps` control steps after the episode start (default: the middle
of scenario.collision.ttc_steps, the lead time the policies were trained on), and both
states are propagated back from the TCA to t = 0 with the core's own force model and
integrator on the env's step grid (`scenario.generator.propagate_back`, the generator's
backward propagation), so that coasting from t = 0 in the simulator arrives at the CDM's
states at the TCA (to the integrator's round-trip error, micrometres). The epoch is
TCA - lead, the agent's mass, fuel and the radii come from the params.

Collision probability, before and after:

- before (no action): `pc_inputs(cdm)` (object 2 minus object 1, inertial, and the two RTN
  covariances rotated to the inertial frame and summed) and `pc_foster`, hard-body radius
  `hbr_m` (default risk.hbr_m, else the blueprint's r_eff: sat + debris radius + margin);
- after (each controller): the controller flies the episode on a `BatchedCore` of its own
  (`fly`: the evaluation runner's loop, controller.act then core.step, so outcome,
  delta-v and minimum distance are what `satavoid evaluate` would report; a test checks
  they equal `run_controller`'s); the relative state at the flown closest approach to the
  threat is found per control step on the core's closest-approach model (the cubic
  Hermite through both ends' relative states, `dynamics.segment_min_distance`), and the
  Pc is recomputed there with the SAME combined CDM covariance (held at its TCA value in
  the inertial frame: a manoeuvre of metres per second moves the mean, not the
  uncertainty's shape, at this model's accuracy; not the class defaults of
  satavoid.env.knowledge). For no action the flown trajectory is the planned one, so
  pc_after equals pc_before (to the round-trip error).

The CDM's states are what the controllers know: the replay runs with perfect knowledge
(env.knowledge: estimated would add a second, class-drawn estimate error on top of the
operator's estimate). Frames: EME2000, GCRF and ICRF are taken as the core's inertial frame
(they differ by the ~0.02 arcsecond frame bias); anything else is rejected.

Errors: a CDM the reader rejects (missing keyword, unit, non-PSD covariance, ...) and what
the replay adds (non-inertial REF_FRAME, a TCA outside the propagation span - lead_steps
outside 1..env.max_steps-1 or an epoch outside the ephemeris' range -, a state that is not
an Earth orbit, zero relative speed) raise `CdmError` naming the keyword and its line.
"""

from __future__ import annotations

import math
import re
import sys
from dataclasses import dataclass
from datetime import datetime, timedelta
from pathlib import Path

import numpy as np
import pandas as pd

from satavoid.astro import constants as C
from satavoid.astro import dynamics as D
from satavoid.config import EPOCH_MAX_UTC, EPOCH_MIN_UTC, Params, resolve_params
from satavoid.evaluation.risk_eval import MIN_REL_SPEED_MPS, hbr
from satavoid.risk.cdm import (
    INERTIAL_FRAMES,
    Cdm,
    CdmError,
    CdmObject,
    pc_inputs,
    read_kvn,
    read_xml,
)
from satavoid.scenario.blueprint import MAX_ORBIT_RADIUS_M, Blueprint, BlueprintError

# the controllers a replay runs by default, in this order; ppo / dqn only with a model
DEFAULT_CONTROLLERS = ("no_action", "rule_based", "impulsive", "optimal", "ppo", "dqn")
LEARNED = ("ppo", "dqn")
COLUMNS = ("controller", "outcome", "pc_before", "pc_after", "delta_v_mps", "miss_m",
           "min_distance_m", "t_ca_s")
_CCSDS_EPOCH = re.compile(r"^(\d{4})-(?:(\d{2})-(\d{2})|(\d{3}))T(\d{2}):(\d{2}):(\d{2})"
                          r"(\.\d+)?Z?$")


class ReplayError(ValueError):
    """A replay that cannot run as asked (options, controllers); the message names why."""


# ----------------------------------------------------------------------------- lines
def keyword_line(text: str | None, key: str, occurrence: int = 0) -> int | None:
    """Line number (1-based) of the `occurrence`-th KEY in a CDM's KVN or XML text (object
    1's keywords are occurrence 0, object 2's occurrence 1), None when not found."""
    if not text:
        return None
    if text.lstrip().startswith("<"):
        pat = re.compile(rf"<(?:\w+:)?{re.escape(key)}[\s>/]")
    else:
        pat = re.compile(rf"^\s*{re.escape(key)}\s*=")
    seen = 0
    for n, line in enumerate(text.splitlines(), start=1):
        if pat.search(line):
            if seen == occurrence:
                return n
            seen += 1
    return None


def _at(text: str | None, key: str, occurrence: int = 0) -> str:
    n = keyword_line(text, key, occurrence)
    return f"line {n}: " if n is not None else ""


def _occ(obj: CdmObject) -> int:
    return 0 if obj.object == "OBJECT1" else 1


# ----------------------------------------------------------------------------- checks
def parse_tca(cdm: Cdm, text: str | None = None) -> datetime:
    """The CDM's TCA (YYYY-MM-DDThh:mm:ss[.d] or YYYY-DDDThh:mm:ss[.d], UTC) as a naive
    UTC datetime, rounded to the microsecond."""
    m = _CCSDS_EPOCH.match(cdm.tca.strip())
    where = _at(text, "TCA")
    if not m:
        raise CdmError(f"{where}TCA {cdm.tca!r} is not a CCSDS epoch")
    year, mon, day, doy, hh, mm, ss, frac = m.groups()
    try:
        if doy is not None:
            base = datetime(int(year), 1, 1) + timedelta(days=int(doy) - 1)
            if base.year != int(year):
                raise ValueError(f"day of year {doy} is past the end of {year}")
        else:
            base = datetime(int(year), int(mon), int(day))
        t = base.replace(hour=int(hh), minute=int(mm), second=int(ss))
    except ValueError as exc:
        raise CdmError(f"{where}TCA {cdm.tca!r} is not a valid UTC date-time ({exc}; leap "
                       "seconds are not supported)") from None
    if frac:
        t += timedelta(microseconds=round(float(frac) * 1e6))
    return t


def check_inertial(cdm: Cdm, text: str | None = None) -> None:
    """CdmError naming REF_FRAME and its line unless both states are inertial."""
    for o in (cdm.object1, cdm.object2):
        if o.ref_frame.strip().upper() not in INERTIAL_FRAMES:
            raise CdmError(f"{_at(text, 'REF_FRAME', _occ(o))}{o.object} REF_FRAME = "
                           f"{o.ref_frame!r} is not an inertial frame "
                           f"({', '.join(INERTIAL_FRAMES)}): the replay propagates inertial "
                           "states; convert the state first")


def check_earth_orbit(obj: CdmObject, text: str | None = None) -> None:
    """CdmError naming the state keywords and their line unless `obj`'s state is a bound
    Earth orbit that stays above the surface (radius, energy, perigee)."""
    r = np.asarray(obj.r_m, float)
    v = np.asarray(obj.v_mps, float)
    rn, vn = float(np.linalg.norm(r)), float(np.linalg.norm(v))
    k = _occ(obj)
    pos = f"{_at(text, 'X', k)}{obj.object} X, Y, Z"
    vel = f"{_at(text, 'X_DOT', k)}{obj.object} X_DOT, Y_DOT, Z_DOT"
    if rn <= C.R_EARTH_M:
        raise CdmError(f"{pos}: radius {rn / 1e3:.3f} km is inside the Earth (radius "
                       f"{C.R_EARTH_M / 1e3:.3f} km): not an Earth orbit")
    if rn > MAX_ORBIT_RADIUS_M:
        raise CdmError(f"{pos}: radius {rn / 1e3:.6g} km is beyond "
                       f"{MAX_ORBIT_RADIUS_M / 1e3:.6g} km: not an Earth orbit")
    mu = C.MU_EARTH_M3PS2
    energy = 0.5 * vn * vn - mu / rn
    if energy >= 0.0:
        raise CdmError(f"{vel}: speed {vn / 1e3:.4f} km/s at radius {rn / 1e3:.3f} km is at "
                       f"or above the escape speed {math.sqrt(2 * mu / rn) / 1e3:.4f} km/s: "
                       "not a bound Earth orbit")
    a = -mu / (2.0 * energy)
    h = float(np.linalg.norm(np.cross(r, v)))
    e = math.sqrt(max(0.0, 1.0 - h * h / (mu * a)))
    rp = a * (1.0 - e)
    if rp <= C.R_EARTH_M:
        raise CdmError(f"{vel}: with X, Y, Z the orbit's perigee radius {rp / 1e3:.3f} km is "
                       f"below the Earth's surface ({C.R_EARTH_M / 1e3:.3f} km): a suborbital "
                       "trajectory, not an Earth orbit")


def default_lead_steps(params: Params) -> int:
    """The middle of scenario.collision.ttc_steps: the lead the policies were trained on."""
    lo, hi = params.scenario.collision.ttc_steps
    return (int(lo) + int(hi)) // 2


def _lead(params: Params, cdm: Cdm, lead_steps, text: str | None) -> int:
    n_max = params.env.max_steps
    if lead_steps is None:
        lead_steps = default_lead_steps(params)
    ok = (isinstance(lead_steps, int | np.integer) and not isinstance(lead_steps, bool)
          and 1 <= int(lead_steps) <= n_max - 1)
    if not ok:
        raise CdmError(
            f"{_at(text, 'TCA')}TCA {cdm.tca}: lead_steps {lead_steps!r} puts the TCA outside "
            f"the propagation span: the TCA must fall 1..{n_max - 1} whole control steps "
            f"(env.max_steps = {n_max}, {params.physics.control_interval_s:g} s each) after "
            "the episode start")
    return int(lead_steps)


# ----------------------------------------------------------------------------- blueprint
def _epoch_text(t: datetime) -> str:
    return t.strftime("%Y-%m-%dT%H:%M:%S.%f" if t.microsecond else "%Y-%m-%dT%H:%M:%S")


def _norad(obj: CdmObject) -> int | None:
    d = obj.object_designator.strip()
    return int(d) if obj.catalog_name.strip().upper() == "SATCAT" and d.isdigit() else None


def cdm_to_blueprint(cdm: Cdm, params: Params, lead_steps: int | None = None, *,
                     text: str | None = None) -> Blueprint:
    """The one-debris episode of `cdm` (module docstring). `text`: the CDM's source text,
    for the line numbers in error messages."""
    from satavoid.astro.ephemeris import ephemeris_table
    from satavoid.scenario.generator import gmst_deg, propagate_back

    params = resolve_params(params)
    check_inertial(cdm, text)
    o1, o2 = cdm.object1, cdm.object2
    for o in (o1, o2):
        check_earth_orbit(o, text)
    rel_v = np.asarray(o2.v_mps, float) - np.asarray(o1.v_mps, float)
    speed = float(np.linalg.norm(rel_v))
    if speed <= MIN_REL_SPEED_MPS:
        raise CdmError(f"{_at(text, 'X_DOT', 1)}OBJECT2 X_DOT, Y_DOT, Z_DOT equal OBJECT1's "
                       f"(relative speed {speed:.3g} m/s): the 2-D Pc of a short encounter is "
                       "undefined")
    tca = parse_tca(cdm, text)
    lead_n = _lead(params, cdm, lead_steps, text)
    ctrl_s = params.physics.control_interval_s
    lead_s = lead_n * ctrl_s
    epoch = tca - timedelta(seconds=lead_s)
    duration_s = params.env.max_steps * ctrl_s + ctrl_s  # what BatchedCore tabulates
    if not (EPOCH_MIN_UTC <= epoch and epoch + timedelta(seconds=duration_s) < EPOCH_MAX_UTC):
        raise CdmError(f"{_at(text, 'TCA')}TCA {cdm.tca}: the episode around it "
                       f"({_epoch_text(epoch)} + {duration_s:g} s) is outside "
                       f"{EPOCH_MIN_UTC.year}..{EPOCH_MAX_UTC.year}, the range of the Sun / "
                       "Moon ephemeris: outside the propagation span")
    epoch_s = _epoch_text(epoch)
    ph = params.physics
    table = ephemeris_table(epoch_s, duration_s, ph.ephemeris_grid_s, params.ephemeris())
    r_tca = np.stack([o1.r_m, o2.r_m]).astype(float)
    v_tca = np.stack([o1.v_mps, o2.v_mps]).astype(float)
    r0, v0 = propagate_back(params, r_tca, v_tca, lead_s, 0.0, table)
    sc = params.scenario
    theta = math.degrees(math.atan2(r0[0, 1], r0[0, 0]))
    lon = (theta - gmst_deg(epoch) + 180.0) % 360.0 - 180.0
    norad = _norad(o2)
    try:
        bp = Blueprint(
            split="cdm", index=0, seed=0, epoch_utc=epoch_s,
            agent_r_m=r0[0], agent_v_mps=v0[0],
            agent_mass_kg=sc.agent_mass_kg, agent_fuel_kg=sc.agent_fuel_kg,
            debris_r_m=r0[1:], debris_v_mps=v0[1:],
            threat_index=[0], threat_tca_s=[lead_s],
            threat_miss_m=(r_tca[1] - r_tca[0])[None], threat_rel_speed_mps=[speed],
            debris_radius_m=sc.debris_radius_m, sat_radius_m=sc.sat_radius_m,
            margin_m=sc.margin_m, stage="cdm", source="cdm", slot_longitude_deg=lon,
            debris_norad=[norad] if norad is not None else [],
        )
        bp.validate(obs_capacity=params.env.obs_debris,
                    horizon_s=params.env.max_steps * ctrl_s)
    except BlueprintError as exc:
        raise CdmError(f"{_at(text, 'TCA')}the CDM's states propagated back {lead_s:g} s from "
                       f"TCA {cdm.tca} do not make a valid episode: {exc}") from None
    return bp


# ----------------------------------------------------------------------------- Pc
def cdm_hbr(params: Params, bp: Blueprint, hbr_m: float | None = None) -> float:
    """The hard-body radius: `hbr_m`, else risk.hbr_m, else the blueprint's r_eff."""
    h = hbr(params, bp) if hbr_m is None else hbr_m
    if isinstance(h, bool) or not isinstance(h, int | float) or not (0 < h < math.inf):
        raise ReplayError(f"the hard-body radius (--hbr) must be a positive number of metres, "
                          f"got {h!r}")
    return float(h)


def cdm_pc(cdm: Cdm, hbr_m: float, r_rel_m=None, v_rel_mps=None,
           text: str | None = None) -> float:
    """Foster 2-D Pc with the CDM's combined covariance, at the CDM's relative state or at
    (r_rel_m, v_rel_mps) (object 2 minus object 1, inertial)."""
    from satavoid.risk.covariance import CovarianceError
    from satavoid.risk.frame import DegenerateEncounterError, RiskInputError
    from satavoid.risk.pc import pc_foster

    r, v, cov = pc_inputs(cdm)
    if r_rel_m is not None:
        r, v = np.asarray(r_rel_m, float), np.asarray(v_rel_mps, float)
    try:
        return float(pc_foster(r, v, cov[:3, :3], hbr_m))
    except (CovarianceError, DegenerateEncounterError, RiskInputError) as exc:
        raise CdmError(f"{_at(text, 'CR_R')}OBJECT1 + OBJECT2 covariance (CR_R .. CN_N): "
                       f"no 2-D Pc: {exc}") from None


# ----------------------------------------------------------------------------- flight
@dataclass
class Flight:
    """What a controller flew on a CDM's episode."""

    outcome: str
    delta_v_mps: float
    min_distance_m: float  # closest approach to any object (the core's, = the runner's)
    miss_m: float  # closest approach to the threat
    t_ca_s: float  # its elapsed time
    r_rel_m: np.ndarray  # (3,) threat minus agent there, inertial
    v_rel_mps: np.ndarray


def _hermite(p0, w0, p1, w1, dt_s: float, s: float):
    """Position and velocity at fraction s on the cubic Hermite through both ends (the
    path `dynamics.segment_min_distance` minimises over)."""
    m0, m1 = w0 * dt_s, w1 * dt_s
    s2, s3 = s * s, s * s * s
    p = ((2 * s3 - 3 * s2 + 1) * p0 + (s3 - 2 * s2 + s) * m0 + (3 * s2 - 2 * s3) * p1
         + (s3 - s2) * m1)
    dp = (6 * s2 - 6 * s) * (p0 - p1) + (3 * s2 - 4 * s + 1) * m0 + (3 * s2 - 2 * s) * m1
    return p, dp / dt_s


def fly(params: Params, controller, bp: Blueprint) -> Flight:
    """Run `controller` on `bp` to the episode's end, as the evaluation runner does
    (BatchedCore, eval reward set; controller.reset, then act / step), tracking the closest
    approach to the blueprint's threat control step by control step."""
    from satavoid.env.core import OUTCOMES, BatchedCore

    core = BatchedCore(params, 1, "eval", capacity=max(bp.n_debris, 1))
    slots = np.arange(1)
    core.load(slots, [bp])
    controller.reset(core, slots)
    j = int(bp.threat_index[0])

    def rel():
        r, v = core.true_relative()
        return r[0, j].copy(), v[0, j].copy(), float(core.t[0])

    p1, w1, t1 = rel()
    best = (math.inf, 0.0, p1, w1, p1, w1, 0.0, 1.0)
    while core.active[0]:
        p0, w0, t0 = p1, w1, t1
        core.step(controller.act(core))
        p1, w1, t1 = rel()
        d, s = D.segment_min_distance(p0, w0, p1, w1, t1 - t0)
        if float(d) < best[0]:
            best = (float(d), float(s), p0, w0, p1, w1, t0, t1 - t0)
    d, s, p0, w0, p1, w1, t0, dt = best
    r_ca, v_ca = _hermite(p0, w0, p1, w1, dt, s)
    return Flight(outcome=OUTCOMES[int(core.outcome[0])], delta_v_mps=float(core.dv_cum[0]),
                  min_distance_m=float(core.d_min_ep[0]), miss_m=d, t_ca_s=t0 + s * dt,
                  r_rel_m=r_ca, v_rel_mps=v_ca)


# ----------------------------------------------------------------------------- controllers
def resolve_controllers(params: Params, names=None, models_dir=None):
    """(controllers, notices): `names` (default DEFAULT_CONTROLLERS) made with
    `make_controller`; ppo / dqn only when models_dir/<name>/model.zip exists and matches
    the params (`check_model`), else skipped with a notice."""
    from satavoid.controllers import CONTROLLER_NAMES, make_controller
    from satavoid.controllers.model_spec import ModelSpecError, check_model

    names = list(DEFAULT_CONTROLLERS if names is None else names)
    if not names:
        raise ReplayError("no controller given (--controllers)")
    for n in names:
        if n not in CONTROLLER_NAMES:
            raise ReplayError(f"unknown controller {n!r} (--controllers); known controllers: "
                              f"{', '.join(CONTROLLER_NAMES)}")
        if names.count(n) > 1:
            raise ReplayError(f"controller {n!r} is listed twice (--controllers)")
    models = params.path(models_dir if models_dir is not None
                         else params.evaluation.models_dir)
    ctrls, notices = [], []
    for n in names:
        path = None
        if n in LEARNED:
            path = Path(models) / n / "model.zip"
            if not path.is_file():
                notices.append(f"skipped {n}: no model at {path} (produced by "
                               f"`dvc repro train_{n}`)")
                continue
            try:
                check_model(path, params, n)
            except ModelSpecError as exc:
                notices.append(f"skipped {n}: {' '.join(str(exc).split())}")
                continue
        ctrls.append(make_controller(n, params, model_path=path))
    return ctrls, notices


# ----------------------------------------------------------------------------- replay
def read_cdm_text(path) -> tuple[Cdm, str]:
    """(Cdm, its text) of a KVN or XML file, told apart by content as `risk.cdm.read_cdm`
    does (XML when the first non-blank character is '<'; the suffix is not trusted).
    Errors are prefixed with the path."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise CdmError(f"{p}: cannot read: {exc}") from None
    try:
        return (read_xml(text) if text.lstrip().startswith("<") else read_kvn(text)), text
    except CdmError as exc:
        raise CdmError(f"{p}: {exc}") from None


def _perfect_knowledge(params: Params) -> Params:
    if params.env.knowledge == "perfect":
        return params
    return params.model_copy(update={"env": params.env.model_copy(
        update={"knowledge": "perfect"})})


def replay(path, params=None, controllers=None, models_dir=None, *,
           lead_steps: int | None = None, hbr_m: float | None = None,
           echo=print) -> pd.DataFrame:
    """Every controller on the CDM at `path`; one row per controller (COLUMNS): outcome,
    pc_before (no action, the CDM's covariances), pc_after (the flown closest approach,
    the same covariances), delta_v_mps, miss_m (the flown closest approach to the threat),
    min_distance_m (to any object), t_ca_s (its elapsed time; the TCA is at lead).
    The conjunction's summary is in DataFrame.attrs; notices (skipped models) go to
    `echo` and attrs["notices"]."""
    params = resolve_params(params)
    cdm, text = read_cdm_text(path)
    notices = []
    if params.env.knowledge != "perfect":
        notices.append("env.knowledge: estimated is not used: the CDM's states are what the "
                       "controllers know (perfect knowledge)")
    params = _perfect_knowledge(params)
    try:
        bp = cdm_to_blueprint(cdm, params, lead_steps, text=text)
        hbr_used = cdm_hbr(params, bp, hbr_m)
        pc_before = cdm_pc(cdm, hbr_used, text=text)
    except CdmError as exc:
        raise CdmError(f"{path}: {exc}") from None
    ctrls, skipped = resolve_controllers(params, controllers, models_dir)
    notices += skipped
    for n in notices:
        echo(f"NOTICE: {n}")
    if not ctrls:
        raise ReplayError("none of the controllers asked for can run (" + "; ".join(skipped)
                          + ")")
    rows = []
    for ctrl in ctrls:
        f = fly(params, ctrl, bp)
        rows.append({"controller": ctrl.name, "outcome": f.outcome, "pc_before": pc_before,
                     "pc_after": cdm_pc(cdm, hbr_used, f.r_rel_m, f.v_rel_mps, text=text),
                     "delta_v_mps": f.delta_v_mps, "miss_m": f.miss_m,
                     "min_distance_m": f.min_distance_m, "t_ca_s": f.t_ca_s})
    df = pd.DataFrame(rows, columns=list(COLUMNS))
    df.attrs.update(
        path=str(path), message_id=cdm.message_id, tca=cdm.tca,
        object1=cdm.object1.object_name, object2=cdm.object2.object_name,
        miss_distance_m=float(np.linalg.norm(cdm.object2.r_m - cdm.object1.r_m)),
        relative_speed_mps=float(bp.threat_rel_speed_mps[0]), hbr_m=hbr_used,
        lead_steps=int(round(bp.threat_tca_s[0] / params.physics.control_interval_s)),
        lead_s=float(bp.threat_tca_s[0]), epoch_utc=bp.epoch_utc,
        cdm_collision_probability=cdm.collision_probability,
        cdm_collision_probability_method=cdm.collision_probability_method,
        notices=notices)
    return df


def format_table(df: pd.DataFrame) -> str:
    """The replay's result as text: the conjunction, then one line per controller."""
    a = df.attrs
    lines = []
    if a:
        lines.append(f"CDM {a['path']}: MESSAGE_ID {a['message_id']}, TCA {a['tca']}, "
                     f"{a['object1']} (OBJECT1, agent) vs {a['object2']} (OBJECT2)")
        lines.append(f"  miss {a['miss_distance_m']:.3f} m at {a['relative_speed_mps']:.3f} "
                     f"m/s; TCA placed {a['lead_steps']} control steps ({a['lead_s']:g} s) "
                     f"after the episode start, epoch {a['epoch_utc']}")
        cdm_pc = a.get("cdm_collision_probability")
        stated = (f" (the CDM states {cdm_pc:.4e}, "
                  f"{a.get('cdm_collision_probability_method') or 'method not given'})"
                  if cdm_pc is not None else "")
        pc0 = df["pc_before"].iloc[0] if len(df) else float("nan")
        if cdm_pc is not None and not math.isclose(pc0, cdm_pc, rel_tol=0.01):
            stated += ("; differs by more than 1 %: does the CDM assume another hard-body "
                       "radius (--hbr) or Pc method?")
        lines.append(f"  Pc before (Foster, HBR {a['hbr_m']:g} m, the CDM's covariances): "
                     f"{pc0:.4e}{stated}")
    fmt = {"pc_before": "{:.4e}".format, "pc_after": "{:.4e}".format,
           "delta_v_mps": "{:.4f}".format, "miss_m": "{:.3f}".format,
           "min_distance_m": "{:.3f}".format, "t_ca_s": "{:.3f}".format}
    lines.append(df.to_string(index=False, formatters=fmt))
    return "\n".join(lines)


# ----------------------------------------------------------------------------- CLI
def cli_run(args) -> int:
    """`satavoid replay-cdm`: the table on stdout; a bad CDM or option: one line, exit 2."""
    from satavoid.config import load_params
    from satavoid.fileio import atomic_write_text

    params = load_params(args.params)  # a ConfigError is satavoid.cli's to report
    names = ([n.strip() for n in args.controllers.split(",") if n.strip()]
             if args.controllers is not None else None)
    try:
        df = replay(args.file, params, names, args.models_dir, lead_steps=args.lead_steps,
                    hbr_m=args.hbr)
    except (CdmError, ReplayError) as err:
        print(f"satavoid replay-cdm: error: {' '.join(str(err).split())}", file=sys.stderr)
        return 2
    print(format_table(df))
    if args.csv:
        out = atomic_write_text(args.csv, df.to_csv(index=False))
        print(f"wrote {out}")
    return 0


__all__ = ["COLUMNS", "DEFAULT_CONTROLLERS", "Flight", "ReplayError", "cdm_hbr", "cdm_pc",
           "cdm_to_blueprint", "check_earth_orbit", "check_inertial", "cli_run",
           "default_lead_steps", "fly", "format_table", "keyword_line", "parse_tca",
           "read_cdm_text", "replay", "resolve_controllers"]
