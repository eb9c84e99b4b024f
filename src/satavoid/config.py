"""params.yaml schema: frozen pydantic models, unknown keys forbidden.

`load_params()` is the only way code reads params.yaml. Any unknown, mistyped or
out-of-range key stops with a `ConfigError` whose message names the dotted key path.

Scalars are strict (`Float`, `Int`, `Bool`): a float is finite (no .inf / .nan, in any
spelling) and takes a number, YAML ints included, but no bool and no string (except the
exponent notation PyYAML leaves a string, 3e-4); an int takes an integer or a whole float
(1.0e+6, 1e6), never a bool, a string such as "10", or 10.5; a bool takes a YAML boolean
only. The file must be a non-empty mapping without repeated keys. The schema's
defaults are params.yaml's values (tests/test_config.py checks every key), and the
cross-checks below catch at load what would otherwise fail far away or silently.
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
import re
from datetime import date, datetime, timedelta
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import (
    AllowInfNan,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    PrivateAttr,
    Strict,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)

REPO_ROOT = Path(__file__).resolve().parents[2]
# the defaults shipped with the package (package data, equal to the repo's params.yaml:
# tests/test_cli.py), so an installed satavoid works without the repo
PACKAGED_PARAMS = Path(__file__).resolve().parent / "defaults" / "params.yaml"


def _checkout_params() -> Path | None:
    """The source checkout's params.yaml when this module runs from one (src/satavoid/ in a
    folder holding pyproject.toml and params.yaml); None for an installed copy."""
    if Path(__file__).resolve().parent.parent.name != "src":
        return None
    pyproject, params = REPO_ROOT / "pyproject.toml", REPO_ROOT / "params.yaml"
    return params if pyproject.is_file() and params.is_file() else None


CHECKOUT_PARAMS = _checkout_params()
# the params file of the project this code belongs to: the checkout's, else the packaged one
DEFAULT_PARAMS = CHECKOUT_PARAMS if CHECKOUT_PARAMS is not None else PACKAGED_PARAMS


# a number in exponent notation without a dot or an exponent sign (3e-4, 1e6) is a float
# in YAML 1.2 and JSON, but a string to PyYAML (YAML 1.1): taken as the number it means
_SCI_NUMBER = re.compile(r"[-+]?([0-9]+\.?[0-9]*|\.[0-9]+)[eE][-+]?[0-9]+")


def _sci_to_float(value: Any) -> Any:
    if isinstance(value, str) and _SCI_NUMBER.fullmatch(value):
        return float(value)
    return value


def _whole_float_to_int(value: Any) -> Any:
    # a whole float (1.0e+6, or 1e6 as above) for an int field; 10.5, inf and nan stay
    # floats and fail
    value = _sci_to_float(value)
    if type(value) is float and value.is_integer():
        return int(value)
    return value


# the scalar types every field is built from (strict: see the module docstring)
Float = Annotated[float, BeforeValidator(_sci_to_float), Strict(), AllowInfNan(False)]
Int = Annotated[int, BeforeValidator(_whole_float_to_int), Strict()]
Bool = Annotated[bool, Strict()]

PosFloat = Annotated[Float, Field(gt=0)]
NonNegFloat = Annotated[Float, Field(ge=0)]
Prob = Annotated[Float, Field(ge=0, le=1)]
PosInt = Annotated[Int, Field(gt=0)]
NonNegInt = Annotated[Int, Field(ge=0)]
Seed = Annotated[Int, Field(ge=0, lt=2**63)]

_UNHASHED_WHEN_OFF = "unhashed_when_off"


def _off_unhashed() -> Any:
    """Default None for a knob added after runs were recorded: while it is off (None) it
    is left out of Params.hash(), so those runs keep their params hash; once set, it
    counts like any other knob."""
    return Field(default=None, json_schema_extra={_UNHASHED_WHEN_OFF: True})


def _drop_unhashed_off(model: BaseModel, dump: dict[str, Any]) -> None:
    """Remove from `dump` (model.model_dump(mode="json")) the knobs made with
    _off_unhashed() that are off, at any depth."""
    for name, info in type(model).model_fields.items():
        value = getattr(model, name)
        if (info.json_schema_extra or {}).get(_UNHASHED_WHEN_OFF) and value is None:
            dump.pop(name, None)
        elif isinstance(value, BaseModel) and isinstance(dump.get(name), dict):
            _drop_unhashed_off(value, dump[name])


# epochs the builtin ephemeris (ERFA epv00 / moon98, astropy's `builtin`) is used for
EPOCH_MIN_UTC = datetime(1950, 1, 1)
EPOCH_MAX_UTC = datetime(2100, 1, 1)


class ConfigError(ValueError):
    """A params.yaml problem; the message names the offending key."""


class _KeyedError(ValueError):
    """A validator's error about `key` (dotted, relative to the model that raises it), so
    the ConfigError names the full dotted path, e.g. scenario.collision.ttc_steps."""

    def __init__(self, key: str, message: str):
        super().__init__(message)
        self.key = key


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True,
                              allow_inf_nan=False)


def _check_range(name: str, lo: float, hi: float) -> None:
    if lo > hi:
        raise _KeyedError(name, f"lower bound {lo} exceeds upper bound {hi}")


def parse_utc_epoch(value: str) -> datetime:
    """`value`, an ISO-8601 UTC date-time string, as a naive UTC datetime. ValueError unless
    it parses, carries no offset other than UTC (Z, +00:00) and lies in
    [EPOCH_MIN_UTC, EPOCH_MAX_UTC), the range the builtin ephemeris is used for."""
    if isinstance(value, (date, datetime)):
        raise ValueError("must be a quoted string: YAML reads an unquoted date-time as a "
                         f"timestamp; write it as '{value.isoformat()}'")
    if not isinstance(value, str):
        raise ValueError(f"must be an ISO-8601 UTC date-time string, got {type(value).__name__}")
    try:
        t = datetime.fromisoformat(value)
    except ValueError:
        raise ValueError(f"must be an ISO-8601 UTC date-time such as '2024-12-03T00:00:00' "
                         f"(got {value!r})") from None
    if t.tzinfo is not None:
        if t.utcoffset() != timedelta(0):
            raise ValueError(f"must be UTC (no offset, Z or +00:00), got {value!r}")
        t = t.replace(tzinfo=None)  # the offset is zero
    if not EPOCH_MIN_UTC <= t < EPOCH_MAX_UTC:
        raise ValueError(f"{value!r} is outside {EPOCH_MIN_UTC.year}..{EPOCH_MAX_UTC.year}, "
                         "the range the builtin Sun/Moon ephemeris is used for")
    return t


def check_utc_epoch(value: Any) -> str:
    """The epoch validator of the schema (`UtcEpoch`): `value` if `parse_utc_epoch` takes it."""
    parse_utc_epoch(value)
    return value


# an ISO-8601 UTC date-time string (scenario.epoch_utc, tle.synthetic_epoch_utc)
UtcEpoch = Annotated[str, BeforeValidator(check_utc_epoch)]

_ASTROPY_KERNEL_NAME = re.compile(r"de[0-9][0-9][0-9]s?")  # astropy downloads these names
_SPK_HEADERS = (b"DAF/SPK", b"NAIF/DAF")  # first bytes of a SPICE SPK file (jplephem)


def check_ephemeris(value: str, root: Path | None = None) -> str:
    """physics.ephemeris: `builtin`, or the path of a local JPL SPK kernel file (.bsp);
    relative paths are taken from `root` (the params file's folder; None: the working
    directory). Anything else would make astropy download a kernel (or fail) mid-run."""
    allowed = ("allowed: 'builtin' (the default), or the path of an existing local JPL SPK "
               "kernel file ending in .bsp (e.g. /data/de440s.bsp)")
    if value == "builtin":
        return value
    if not value.lower().endswith(".bsp"):
        raise ValueError(f"{value!r} is neither 'builtin' nor a .bsp kernel file; {allowed}; "
                         "kernel names and URLs are not accepted (no downloads)")
    if _ASTROPY_KERNEL_NAME.match(value.lower()):
        raise ValueError(f"{value!r}: astropy takes a value starting with de<3 digits> as a "
                         f"kernel name to download, not as a file; write './{value}' or an "
                         f"absolute path; {allowed}")
    path = Path(value).expanduser()
    if not path.is_absolute():
        path = (root if root is not None else Path.cwd()) / path
    if not path.is_file():
        raise ValueError(f"kernel file {str(path)!r} does not exist (or is not a file); "
                         f"{allowed}")
    with path.open("rb") as fh:
        head = fh.read(8).upper().rstrip()
    if not head.startswith(_SPK_HEADERS):
        raise ValueError(f"{str(path)!r} is not a SPICE SPK kernel (starts with {head!r}, not "
                         f"'DAF/SPK'); {allowed}")
    if importlib.util.find_spec("jplephem") is None:
        raise ValueError(f"{value!r}: a .bsp ephemeris needs the jplephem package (not "
                         "installed); use 'builtin' or install jplephem")
    return value


# --------------------------------------------------------------------------- physics
class PhysicsConfig(_Model):
    integrator: Literal["rk4", "semi_implicit_euler"] = "rk4"
    integration_step_s: PosFloat = 10.0
    control_interval_s: PosFloat = 10.0
    j2: Bool = True
    sun: Bool = True
    moon: Bool = True
    # `builtin`, or a local JPL SPK kernel file (.bsp; relative: from the params file's
    # folder); see check_ephemeris
    ephemeris: str = "builtin"
    ephemeris_grid_s: PosFloat = 1800.0
    # rtn: the `relative` observation is agent-centred RTN, so actions share its frame (an
    # ECI action would need the orbit angle, which that observation does not carry)
    thrust_frame: Literal["eci", "rtn"] = "rtn"
    max_thrust_mps2: PosFloat = 0.15
    isp_s: PosFloat = 300.0

    @model_validator(mode="after")
    def _substeps(self) -> PhysicsConfig:
        n = self.control_interval_s / self.integration_step_s
        if abs(n - round(n)) > 1e-9 or round(n) < 1:
            raise _KeyedError(
                "control_interval_s",
                "control_interval_s must be a whole multiple of integration_step_s "
                f"(got {self.control_interval_s} / {self.integration_step_s})"
            )
        return self

    @field_validator("ephemeris")
    @classmethod
    def _ephemeris(cls, value: str, info: ValidationInfo) -> str:
        return check_ephemeris(value, (info.context or {}).get("root"))

    @property
    def substeps(self) -> int:
        return int(round(self.control_interval_s / self.integration_step_s))


# --------------------------------------------------------------------------- TLE data
class TleConfig(_Model):
    base_url: str = "https://celestrak.org/NORAD/elements/gp.php"
    groups: tuple[str, ...] = (
        "geo",
        "cosmos-2251-debris",
        "fengyun-1c-debris",
        "iridium-33-debris",
        "cosmos-1408-debris",
    )
    timeout_s: PosFloat = 20.0
    retries: NonNegInt = 3
    backoff_s: NonNegFloat = 2.0
    min_refetch_interval_s: NonNegFloat = 7200.0
    user_agent: str = "satavoid/0.1 (research pipeline; collision-avoidance study)"
    offline: Bool = False
    snapshot_dir: str | None = "../shared/data/celestrak-2024-12-03"
    snapshot_files: dict[str, str] = Field(
        default_factory=lambda: {
            "geo": "active.tle",
            "cosmos-2251-debris": "cosmos-2251-debris.tle",
            "fengyun-1c-debris": "fengyun-1c-debris.tle",
            "iridium-33-debris": "iridium-33-debris.tle",
            "cosmos-1408-debris": "cosmos-1408-debris.tle",
        }
    )
    synthetic_seed: Seed = 424242
    synthetic_geo_count: PosInt = 600
    synthetic_debris_count: PosInt = 200
    synthetic_epoch_utc: UtcEpoch = "2024-12-03T00:00:00"  # newest epoch of the synthetic catalog
    # Epoch sanity window (satavoid.astro.tle.epoch_window): an element set is rejected when
    # its epoch is more than max_epoch_age_days before, or max_epoch_ahead_days after, the
    # catalogue's reference time (download time; snapshot: its file's median epoch;
    # synthetic: synthetic_epoch_utc). Measured on celestrak-2024-12-03: up to 28.3 days
    # before (debris groups) and 15.0 days after (TESS) a file's median epoch.
    max_epoch_age_days: PosFloat = 60.0
    max_epoch_ahead_days: NonNegFloat = 30.0
    # GEO-regime classifier (satavoid.astro.tle.geo_mask), used to cut the snapshot's
    # active.tle down to the `geo` group: mean motion in [lo, hi] rev/day, eccentricity
    # below the maximum, inclination up to the maximum (180: IGSO ring crossers included).
    geo_mean_motion_rev_per_day: tuple[PosFloat, PosFloat] = (0.9, 1.1)
    geo_max_eccentricity: Annotated[Float, Field(gt=0, le=1)] = 0.1
    geo_max_inclination_deg: Annotated[Float, Field(gt=0, le=180)] = 180.0
    out_dir: str = "data/raw/tle"

    @model_validator(mode="after")
    def _tle_ranges(self) -> TleConfig:
        _check_range("geo_mean_motion_rev_per_day", *self.geo_mean_motion_rev_per_day)
        if len(set(self.groups)) != len(self.groups):
            raise ValueError(f"groups must not repeat (got {list(self.groups)})")
        return self


# --------------------------------------------------------------------------- scenarios
class SplitConfig(_Model):
    seed: Seed
    episodes: PosInt


class CollisionConfig(_Model):
    probability: Prob = 1.0
    guarantee: Bool = False
    n_threats: tuple[PosInt, PosInt] = (1, 1)
    # a threat's closest approach falls inside control step k of the episode, k drawn
    # uniformly from [lo, hi] (scenario generator): hi must stay below every episode length
    ttc_steps: tuple[PosInt, PosInt] = (18, 22)
    miss_fraction: tuple[NonNegFloat, NonNegFloat] = (0.0, 0.5)
    max_redraws: PosInt = 50

    @model_validator(mode="after")
    def _ranges(self) -> CollisionConfig:
        _check_range("n_threats", *self.n_threats)
        _check_range("ttc_steps", *self.ttc_steps)
        _check_range("miss_fraction", *self.miss_fraction)
        if self.miss_fraction[1] >= 1.0:
            raise _KeyedError("miss_fraction",
                              "miss_fraction must stay below 1 (a fraction of r_eff)")
        return self


class ScenarioConfig(_Model):
    source: Literal["synthetic", "tle"] = "synthetic"
    # episodes start at epoch_utc + U(0, epoch_spread_days) (synthetic source), inside
    # [EPOCH_MIN_UTC, EPOCH_MAX_UTC)
    epoch_utc: UtcEpoch = "2024-12-03T00:00:00"
    epoch_spread_days: NonNegFloat = 365.0
    slot_longitude_deg: tuple[Float, Float] = (-180.0, 180.0)
    agent_mass_kg: PosFloat = 1000.0
    agent_fuel_kg: PosFloat = 300.0
    sat_radius_m: PosFloat = 5.0
    margin_m: NonNegFloat = 5.0
    debris_radius_m: PosFloat = 50.0
    max_debris: PosInt = 100
    n_debris: tuple[PosInt, PosInt] = (10, 40)
    background_range_m: tuple[PosFloat, PosFloat] = (5_000.0, 200_000.0)
    relative_speed_mps: tuple[PosFloat, PosFloat] = (10.0, 1500.0)
    background_clearance_m: NonNegFloat = 2000.0  # background objects' predicted miss floor
    collision: CollisionConfig = CollisionConfig()
    train: SplitConfig = SplitConfig(seed=1001, episodes=2000)
    validation: SplitConfig = SplitConfig(seed=2002, episodes=100)
    eval: SplitConfig = SplitConfig(seed=3003, episodes=1000)
    out_dir: str = "data/blueprints"

    @model_validator(mode="after")
    def _ranges(self) -> ScenarioConfig:
        _check_range("n_debris", *self.n_debris)
        _check_range("background_range_m", *self.background_range_m)
        _check_range("relative_speed_mps", *self.relative_speed_mps)
        _check_range("slot_longitude_deg", *self.slot_longitude_deg)
        if self.n_debris[1] > self.max_debris:
            raise _KeyedError("n_debris", f"n_debris upper bound {self.n_debris[1]} exceeds "
                              f"max_debris ({self.max_debris})")
        if self.collision.n_threats[1] > self.n_debris[0]:
            # the generator caps the threats at the episode's object count: silently fewer
            raise _KeyedError(
                "collision.n_threats",
                f"upper bound {self.collision.n_threats[1]} exceeds the lower bound of "
                f"scenario.n_debris ({self.n_debris[0]}): threats are part of the episode's "
                "objects, so an episode with fewer objects would silently get fewer threats")
        if self.agent_fuel_kg >= self.agent_mass_kg:
            raise _KeyedError("agent_fuel_kg",
                              "agent_fuel_kg must be below agent_mass_kg (wet mass)")
        seeds = {self.train.seed, self.validation.seed, self.eval.seed}
        if len(seeds) != 3:
            raise _KeyedError("train.seed", "train, validation and eval split seeds must differ")
        end = parse_utc_epoch(self.epoch_utc) + timedelta(days=self.epoch_spread_days)
        if end > EPOCH_MAX_UTC:
            raise _KeyedError(
                "epoch_spread_days",
                f"epoch_utc {self.epoch_utc!r} + epoch_spread_days ({self.epoch_spread_days}) "
                f"= {end.isoformat()} passes {EPOCH_MAX_UTC.isoformat()}, the end of the range "
                "the builtin Sun/Moon ephemeris is used for")
        return self

    @property
    def r_eff_m(self) -> float:
        return self.sat_radius_m + self.debris_radius_m + self.margin_m


# --------------------------------------------------------------------------- env
class EnvConfig(_Model):
    max_steps: PosInt = 1000
    observation: Literal["relative", "paper"] = "relative"
    obs_debris: PosInt = 100
    # `relative` only: how many debris slots the observation shows, the most threatening
    # first (null: all obs_debris); the physics always simulates every debris
    relative_slots: PosInt | None = 8
    station_keeping_tolerance_m: PosFloat = 50_000.0
    threat_horizon_s: PosFloat = 3600.0  # observation: approaching objects ranked by miss
    position_scale_m: PosFloat = 100_000.0
    velocity_scale_mps: PosFloat = 1000.0
    # what a controller sees of the debris: "perfect" (the truth, as in the paper) or
    # "estimated" (each debris' state offset by an error drawn once per episode from its
    # covariance at epoch, risk.classes, and carried along by the state-transition matrix);
    # collisions, the reward and the metrics are always judged on the truth
    knowledge: Literal["perfect", "estimated"] = "perfect"


class RewardCoefficients(_Model):
    collision_penalty: NonNegFloat
    survival: NonNegFloat
    distance: NonNegFloat
    coast_bonus: NonNegFloat
    dv_linear: NonNegFloat
    dv_quadratic: NonNegFloat
    large_burn: NonNegFloat
    smoothness: NonNegFloat
    cumulative: NonNegFloat
    projected_miss: NonNegFloat
    milestone: NonNegFloat


class RewardConfig(_Model):
    safety_buffer_m: NonNegFloat = 1000.0  # B in d_safe = d_coll + B (not in the paper)
    soft_dv_budget_mps: NonNegFloat = 20.0  # v_soft (not in the paper)
    coast_threshold_mps: NonNegFloat = 0.005
    large_burn_threshold_mps: NonNegFloat = 0.2
    smooth_threshold_mps: NonNegFloat = 0.25
    proximity_penalty: NonNegFloat = 0.00015
    distance_cap_m: PosFloat = 8000.0
    projected_cap_m: PosFloat = 15000.0
    closing_weight: NonNegFloat = 0.5
    # whose projected miss d_pm is (the paper does not say): "threat", the approaching object
    # (closest approach within env.threat_horizon_s) with the smallest projected miss, or
    # none (d_pm capped: full term) when nothing approaches; "nearest", the nearest object
    projected_miss_of: Literal["threat", "nearest"] = "threat"
    near_dv_scale: NonNegFloat = 0.6
    cumulative_exponent: PosFloat = 1.3
    milestone_every: PosInt = 100
    train: RewardCoefficients = RewardCoefficients(
        collision_penalty=1000.0,
        survival=0.02,
        distance=0.0002,
        coast_bonus=0.05,
        dv_linear=8.0,
        dv_quadratic=0.8,
        large_burn=4.0,
        smoothness=0.008,
        cumulative=0.3,
        projected_miss=0.0002,
        milestone=0.4,
    )
    eval: RewardCoefficients = RewardCoefficients(
        collision_penalty=50.0,
        survival=2.0,
        distance=1.0,
        coast_bonus=3.0,
        dv_linear=0.5,
        dv_quadratic=0.05,
        large_burn=0.5,
        smoothness=0.0005,
        cumulative=0.02,
        projected_miss=2.0,
        milestone=10.0,
    )


# --------------------------------------------------------------------------- risk
class ObjectClassConfig(_Model):
    """State uncertainty of one class of object at epoch: 1-sigma RTN position and velocity
    (a diagonal RTN covariance) and the spectral density of a white acceleration noise."""

    sigma_position_rtn_m: tuple[PosFloat, PosFloat, PosFloat]
    sigma_velocity_rtn_mps: tuple[PosFloat, PosFloat, PosFloat]
    process_noise_mps2: NonNegFloat = 0.0  # q: velocity variance grows by q^2 per second


class CdmConfig(_Model):
    write: Bool = True  # the evaluate stage writes one CDM per threat of the eval split
    formats: tuple[Literal["kvn", "xml"], ...] = ("kvn", "xml")
    originator: str = "SATAVOID"
    out_dir: str = "data/cdm"

    @model_validator(mode="after")
    def _formats(self) -> CdmConfig:
        if len(set(self.formats)) != len(self.formats):
            raise ValueError(f"formats must not repeat (got {list(self.formats)})")
        if self.write and not self.formats:
            raise ValueError("formats is empty although write is true")
        return self


class RiskConfig(_Model):
    # hard-body radius of the Pc; None: the blueprint's r_eff (sat + debris + margin radii)
    hbr_m: PosFloat | None = None
    agent_class: str = "owner_operator"
    debris_class: str = "tle_debris"
    # assumed orders of magnitude (docs/risk.md): an owner-operator GEO ephemeris (ranging)
    # vs a TLE-derived debris state, whose along-track error is the largest
    classes: dict[str, ObjectClassConfig] = Field(default_factory=lambda: {
        "owner_operator": ObjectClassConfig(sigma_position_rtn_m=(20.0, 100.0, 20.0),
                                            sigma_velocity_rtn_mps=(0.002, 0.004, 0.002),
                                            process_noise_mps2=1e-9),
        "tle_debris": ObjectClassConfig(sigma_position_rtn_m=(200.0, 1000.0, 200.0),
                                        sigma_velocity_rtn_mps=(0.02, 0.04, 0.02),
                                        process_noise_mps2=1e-8),
    })
    # covariances and the state-transition matrix are kept on this grid (interpolated
    # between nodes); the states themselves come from the core at every step
    stm_step_s: PosFloat = 100.0
    cdm: CdmConfig = CdmConfig()

    @model_validator(mode="after")
    def _classes(self) -> RiskConfig:
        for key in ("agent_class", "debris_class"):
            name = getattr(self, key)
            if name not in self.classes:
                raise ValueError(f"{key} {name!r} is not one of risk.classes "
                                 f"({sorted(self.classes)})")
        return self


# --------------------------------------------------------------------------- controllers
class RuleBasedConfig(_Model):
    alpha_d: Float = 3.0
    alpha_tau: Float = 2.5
    tau_crit_s: PosFloat = 240.0
    beta: Float = 0.35
    trigger_distance_factor: PosFloat = 4.0


class ImpulsiveConfig(_Model):
    horizon_s: PosFloat = 600.0
    clearance_factor: PosFloat = 2.0
    min_time_s: PosFloat = 10.0


class OptimalConfig(_Model):
    # planned closest approach = clearance_factor * r_eff: the smallest factor measured to
    # keep >= 99.5% success on the eval split (1.0001: 100%, 6 mm at r_eff = 60 m; 1.0: 50%,
    # the plan lands on the threshold itself), docs/optimal.md
    clearance_factor: Annotated[Float, Field(ge=1.0)] = 1.0001
    fd_step_mps: PosFloat = 1e-3  # finite-difference delta-v for the state-transition block
    max_iterations: PosInt = 20  # burn-schedule fixed point + simulated-feasibility corrections
    replan: Bool = False  # re-plan when a new object comes on a collision course
    replan_horizon_s: PosFloat = 600.0  # screening horizon of the re-plan trigger
    bound_margin: Annotated[Float, Field(ge=0, lt=1)] = 1e-3  # dv_bound_mps *= (1 - margin)


class ControllersConfig(_Model):
    rule_based: RuleBasedConfig = RuleBasedConfig()
    impulsive: ImpulsiveConfig = ImpulsiveConfig()
    optimal: OptimalConfig = OptimalConfig()


# --------------------------------------------------------------------------- training
class CurriculumStage(_Model):
    name: str
    steps: PosInt
    collision_probability: Prob
    debris_radius_m: PosFloat
    # the stage's warning time: scenario.collision.ttc_steps for its draws (None: the
    # scenario's own); validated like it, against the training episode lengths
    ttc_steps: tuple[PosInt, PosInt] | None = None

    @model_validator(mode="after")
    def _ttc_order(self):
        if self.ttc_steps is not None and self.ttc_steps[0] > self.ttc_steps[1]:
            raise _KeyedError("ttc_steps", f"ttc_steps {list(self.ttc_steps)}: low above high")
        return self


class _PPOHyper(_Model):
    """SB3 PPO's hyperparameters, shared by the paper profile's PPO (PPOConfig) and the
    operational one (OperationalPPOConfig), which override the defaults they change."""

    total_timesteps: PosInt = 1_000_000
    n_envs: PosInt = 8
    net_arch: tuple[PosInt, ...] = (256, 256, 128)
    batch_size: PosInt = 256
    n_epochs: PosInt = 10
    learning_rate: PosFloat = 3e-4
    ent_coef: NonNegFloat = 0.01
    vf_coef: NonNegFloat = 0.5
    max_grad_norm: PosFloat = 0.5
    gamma: Annotated[Float, Field(gt=0, le=1)] = 0.995
    gae_lambda: Annotated[Float, Field(gt=0, le=1)] = 0.95
    clip_range: PosFloat = 0.2


class PPOConfig(_PPOHyper):
    n_steps: PosInt = 2048
    target_kl: PosFloat | None = 0.01
    log_std_init: Float = -0.5  # SB3's default is 0.0 (the paper does not say)
    # action head: per-component deadband of the throttle (satavoid.env.action); 0 = paper
    action_deadband: Annotated[Float, Field(ge=0, lt=1)] = 0.05
    # action head: the conjunction gate (satavoid.env.observation.threat_gate). A factor G:
    # the policy's throttle is flown only while the top threat (the `relative` observation's
    # slot 0) approaches with a projected miss below G collision radii, and is zero
    # otherwise; None = no gate (the paper's head). Needs env.observation `relative`.
    threat_gate: Annotated[Float, Field(gt=1, le=1000)] | None = 2.0
    # action head: the policy's throttle authority. Its [-1, 1] output (after deadband and
    # gate) is multiplied by this, so one control step commands at most action_scale of
    # physics.max_thrust_mps2 per axis: a finer throttle, with the gate a dodge is built of
    # small increments until the predicted miss clears it. 1 = the paper's head.
    action_scale: Annotated[Float, Field(gt=0, le=1)] = 0.2
    # action head: urgency. With a time T (s), the authority grows as the top threat's time
    # to closest approach t shrinks below T / action_scale: clip(T / t, action_scale, 1)
    # (satavoid.env.action.authority), so a short warning still gets the miss a dodge needs
    # (the miss a burn buys is ~ delta-v x t). None: the constant action_scale. Needs
    # env.observation `relative`.
    urgency_tca_s: PosFloat | None = 45.0
    # action head: thrust in the encounter plane only. The throttle's component along the top
    # threat's relative velocity (it moves the time of closest approach, not the miss) is
    # removed (satavoid.env.action.encounter_plane). Needs env.observation `relative` and
    # physics.thrust_frame `rtn` (the observation's frame). False: the paper's head.
    encounter_plane: Bool = True
    # training episodes end (truncated, value-bootstrapped) after this many control steps
    # (Params.training_episode_steps); None, or a value >= env.max_steps: env.max_steps.
    # Validation and evaluation always run
    # env.max_steps. The paper does not give its training episode length.
    # 100: the threat arrives at step ~20, so 1M steps hold 10,000 training encounters
    # instead of 1,000; with the 0.05 deadband (params.yaml) 5 seeds collide 0-3 times in
    # 1,000 eval episodes at 13-81 m/s, against 5-11 times with 1,000-step episodes
    # (README "Results")
    max_episode_steps: PosInt | None = 100
    seed: Seed = 7

    @model_validator(mode="after")
    def _batch(self) -> PPOConfig:
        rollout = self.n_steps * self.n_envs
        if self.batch_size > rollout:
            # SB3 would silently train on one whole-rollout mini-batch instead
            raise _KeyedError(
                "batch_size",
                f"batch_size ({self.batch_size}) exceeds the rollout size n_steps * n_envs "
                f"({self.n_steps} * {self.n_envs} = {rollout})")
        if self.batch_size < 2:
            raise _KeyedError("batch_size", "batch_size must be at least 2 (SB3 normalizes the "
                              "advantages per mini-batch)")
        return self


class _DQNHyper(_Model):
    """SB3 DQN's hyperparameters, shared by the paper profile's DQN (DQNConfig) and the
    operational one (OperationalDQNConfig), which override the defaults they change."""

    total_timesteps: PosInt = 1_000_000
    n_envs: PosInt = 8
    net_arch: tuple[PosInt, ...] = (64, 64)
    learning_rate: PosFloat = 3e-4
    buffer_size: PosInt = 200_000
    learning_starts: NonNegInt = 10_000
    batch_size: PosInt = 256
    gamma: Annotated[Float, Field(gt=0, le=1)] = 0.995
    train_freq: PosInt = 4
    gradient_steps: PosInt = 1
    target_update_interval: PosInt = 10_000
    exploration_fraction: Prob = 0.1
    exploration_final_eps: Prob = 0.05
    max_grad_norm: PosFloat = 0.5
    seed: Seed = 11
    log_every_steps: PosInt = 10_000  # progress.csv / MLflow row interval (PPO: every rollout)

    @model_validator(mode="after")
    def _starts(self) -> _DQNHyper:
        if self.learning_starts >= self.total_timesteps:
            raise _KeyedError(
                "learning_starts",
                f"learning_starts ({self.learning_starts}) is not below total_timesteps "
                f"({self.total_timesteps}): DQN would never train")
        return self


class DQNConfig(_DQNHyper):
    a0: Annotated[Float, Field(gt=0, le=1)] = 1.0
    # as training.ppo.max_episode_steps (Params.training_episode_steps); DQN did worse with
    # 200-step episodes than with env.max_steps
    max_episode_steps: PosInt | None = None


# every training stage's warning times (steps before TCA the threat is placed): wider than
# the eval splits' (scenario.collision.ttc_steps, the paper's 18-22), so that PPO is
# trained for the short warnings too (issue 18, docs/robustness.md)
TRAINING_TTC_STEPS = (4, 22)


class TrainingConfig(_Model):
    # the paper's three stages; the last at the eval debris radius (50 m; the paper: 100 m,
    # params-paper-recipe.yaml): a gated policy sizes its dodge for the radius it trains on
    curriculum: tuple[CurriculumStage, ...] = (
        CurriculumStage(name="basic", steps=250_000, collision_probability=0.4,
                        debris_radius_m=25.0, ttc_steps=TRAINING_TTC_STEPS),
        CurriculumStage(name="intermediate", steps=350_000, collision_probability=0.6,
                        debris_radius_m=50.0, ttc_steps=TRAINING_TTC_STEPS),
        CurriculumStage(name="advanced", steps=400_000, collision_probability=1.0,
                        debris_radius_m=50.0, ttc_steps=TRAINING_TTC_STEPS),
    )
    eval_every_steps: PosInt = 20_000
    # the learner sees reward * reward_scale (returns of O(1e3) leave PPO's value head with
    # explained variance 0); logged rewards and metrics stay unscaled
    reward_scale: PosFloat = 0.01
    validation_episodes: PosInt = 50
    torch_threads: PosInt = 1
    use_checkpoint: Literal["best", "final"] = "final"
    tensorboard: Bool = False
    # per-env scenario streams (env seed, rank); None: scenario.train.seed
    env_seed: Seed | None = None
    # resume checkpoints (model, env, RNG, callbacks; DQN: replay buffer) every this many
    # steps, into <cache_dir>/<algo>/ (relative to the working directory, never a DVC out)
    checkpoint_every_steps: PosInt = 100_000
    cache_dir: str = ".cache/train"
    ppo: PPOConfig = PPOConfig()
    dqn: DQNConfig = DQNConfig()

    @model_validator(mode="after")
    def _curriculum(self) -> TrainingConfig:
        names = [st.name for st in self.curriculum]
        for name in names:
            if names.count(name) > 1:
                raise _KeyedError("curriculum", f"stage name {name!r} repeats (stage names "
                                  f"label the progress rows and metrics; got {names})")
        # stage k starts at the sum of the earlier stages' steps (training.common.Curriculum);
        # one that starts at or after the budget would never be trained
        start = 0
        for st in self.curriculum:
            for algo in ("ppo", "dqn"):
                total = getattr(self, algo).total_timesteps
                if start >= total:
                    raise _KeyedError(
                        "curriculum",
                        f"stage {st.name!r} starts at step {start} (the earlier stages' "
                        f"steps), at or after training.{algo}.total_timesteps ({total}): "
                        "it would never be trained; shorten the stages or raise the budget")
            start += st.steps
        return self


# --------------------------------------------------------------------------- evaluation
CONTROLLER_KEYS = ("ppo", "dqn", "rule_based", "impulsive", "no_action", "optimal")


class EvaluationConfig(_Model):
    controllers: tuple[Literal["ppo", "dqn", "rule_based", "impulsive", "no_action",
                               "optimal"], ...] = CONTROLLER_KEYS
    episodes: PosInt | None = None  # None: the whole eval split
    batch_size: PosInt = 250
    telemetry: Bool = True
    row_group_rows: PosInt = 200_000
    # a listed ppo/dqn without its model stops the stage; false: skipped with a notice
    require_models: Bool = True
    models_dir: str = "models"

    @field_validator("controllers")
    @classmethod
    def _unique(cls, value: tuple[str, ...]) -> tuple[str, ...]:
        for key in value:
            if value.count(key) > 1:
                raise ValueError(f"controller {key!r} is listed more than once ({list(value)})")
        return value


class TrackingConfig(_Model):
    tracking_uri: str | None = None  # None: $MLFLOW_TRACKING_URI, else sqlite at repo root
    experiment_name: str = "satavoid"
    # a stage checks the tracking store before it changes anything and gives up after this
    # long (also the MLflow client's HTTP request timeout), naming tracking.tracking_uri
    timeout_s: PosFloat = 10.0


class ReportConfig(_Model):
    dpi: Annotated[Int, Field(ge=150)] = 150
    sample_episodes: PosInt = 3


# --------------------------------------------------------------------------- operational
class ThrusterConfig(_Model):
    thrust_n: PosFloat
    isp_s: PosFloat


class OperationalEnvConfig(_Model):
    """The operational env for learned controllers (satavoid.operational.env): actions,
    reward coefficients, the training event stream. The one definition: the env's core
    takes an instance of this model (`operational.env.env_params`)."""

    seed: Seed = 4005  # training stream (the evaluation uses operational.seed)
    dv_max_mps: PosFloat = 0.002  # per RTN component and decision (rule burns 0.1-0.5 mm/s)
    deadband: Annotated[Float, Field(ge=0, lt=1)] = 0.005  # |a|_2 below it: no burn
    fuel_budget_kg: PosFloat = 0.1  # the fuel_left feature; burns beyond it are cut
    w_risk: NonNegFloat = 1.0  # per decade of final Pc above 10^risk_log10_floor
    risk_log10_floor: Float = -4.3  # log10(pc_target): no risk cost below it
    w_missed: NonNegFloat = 50.0  # final Pc above operational.pc_threshold (a missed event)
    w_dv_per_cmps: NonNegFloat = 30.0  # per cm/s of delta-v
    w_manoeuvre: NonNegFloat = 0.1  # per burn
    w_collision: NonNegFloat = 0.0  # true collision (linear model: true miss < hbr)
    w_box: NonNegFloat = 10.0  # predicted end offset outside the box
    pool_events: PosInt | None = None  # None: fresh events; n: the stream cycles over n
    # the observation also holds the fused-history features (env.HISTORY_FEATURES)
    history_features: Bool = True
    # reward: per manoeuvre on an event whose final CDM without any burn is below
    # operational.pc_threshold (an unnecessary manoeuvre, the operational metric)
    w_unnecessary: NonNegFloat = 1.0
    # training (env.OperationalVecEnv): this fraction of the rounds of n_envs episodes
    # replays recent events that are above operational.pc_threshold at a late CDM k0 (drawn
    # from the last late_start_cdms) without any burn, from k0 on with no burn made: the
    # rare late high-Pc decisions are seen often enough to be learned
    late_start_fraction: Annotated[Float, Field(ge=0, lt=1)] = 0.2
    late_start_cdms: PosInt = 3


class OperationalPPOConfig(_PPOHyper):
    """SB3 PPO on the operational decision env (satavoid.operational.train)."""

    action: Literal["discrete", "box"] = "discrete"  # the decision head (decision.KINDS)
    total_timesteps: PosInt = 600_000
    n_envs: PosInt = 32
    rollout_episodes: PosInt = 8  # PPO's n_steps = this x the decisions per episode
    batch_size: PosInt = 336
    ent_coef: NonNegFloat = 0.0
    net_arch: tuple[PosInt, ...] = (64, 64)
    seed: Seed = 1
    log_every_steps: PosInt = 10_000
    # checkpoint selection (operational.train): None, the model at the end of training
    select_every_steps: PosInt | None = None
    # the last chance (satavoid.operational.decision.last_chance): at the final CDM, a wait
    # while the Pc (burns so far included) is above operational.pc_threshold becomes a burn
    # to 10^this target Pc, in training and in flight; None: off (the policy may wait)
    last_chance_log10: Float | None = _off_unhashed()
    # training only (decision.DecisionVecEnv): every burn the last chance forces costs this
    # many reward units more, so waiting for it is not free; flight and validation are
    # unchanged. None: no cost. Needs last_chance_log10
    last_chance_cost: NonNegFloat | None = _off_unhashed()


class OperationalDQNConfig(_DQNHyper):
    """SB3 DQN on the operational decision env (satavoid.operational.train)."""

    total_timesteps: PosInt = 600_000
    n_envs: PosInt = 32
    target_update_interval: PosInt = 5_000
    exploration_final_eps: Prob = 0.01
    max_grad_norm: PosFloat = 10.0
    seed: Seed = 1
    # checkpoint selection (operational.train): every this many steps and at the end, the
    # policy flies the validation events; the model kept is the best of these checkpoints
    # (more than total_timesteps: the final model only, validated)
    select_every_steps: PosInt | None = 100_000
    # the last chance (satavoid.operational.decision.last_chance): at the final CDM, a wait
    # while the Pc (burns so far included) is above operational.pc_threshold becomes a burn
    # to 10^this target Pc, in training and in flight; None: off (the policy may wait)
    last_chance_log10: Float | None = _off_unhashed()
    # training only (decision.DecisionVecEnv): every burn the last chance forces costs this
    # many reward units more, so waiting for it is not free; flight and validation are
    # unchanged. None: no cost. Needs last_chance_log10
    last_chance_cost: NonNegFloat | None = _off_unhashed()


class OperationalLearnedConfig(_Model):
    """The operational profile's learned controllers (satavoid.operational.decision,
    satavoid.operational.train): the decision head and the training runs."""

    # the discrete head (DQN; PPO with action "discrete"): action i >= 1 fires with target Pc
    # 10^targets_log10[i - 1], action 0 waits
    targets_log10: tuple[Float, ...] = (-4.3, -5.0, -6.0)
    # the box head (PPO with action "box"): fire if a[0] > 0, a[1] = -1 .. 1 mapped linearly
    # onto this log10 target Pc range
    target_log10: tuple[Float, Float] = (-6.0, -4.2)
    # the learned controllers the evaluate_operational stage flies (models/operational/<c>)
    # the training events' first-CDM miss spread (operational.nominal_miss_sigma_max for
    # training only; None: the evaluation's): a smaller spread gives more conjunctions that
    # need a manoeuvre (~2.6 % of the evaluation's events), so the rare decisions that matter
    # are seen often enough; the evaluation keeps operational.nominal_miss_sigma_max
    train_nominal_miss_sigma_max: PosFloat | None = 3.0
    controllers: tuple[Literal["ppo", "dqn"], ...] = ("ppo", "dqn")
    seeds: tuple[Seed, ...] = (1, 2, 3, 4, 5)  # `satavoid operational-seeds`
    # checkpoint selection (<algo>.select_every_steps): the validation events, a stream of
    # their own (neither operational.seed's evaluation events nor operational.env.seed's
    # training ones), drawn as the evaluation's (operational.nominal_miss_sigma_max)
    validation_seed: Seed = 4006
    validation_events: PosInt = 10_000
    ppo: OperationalPPOConfig = OperationalPPOConfig()
    dqn: OperationalDQNConfig = OperationalDQNConfig()

    @model_validator(mode="after")
    def _learned(self) -> OperationalLearnedConfig:
        lo, hi = self.target_log10
        if not -12.0 <= lo < hi < 0.0:
            raise _KeyedError("target_log10", f"target_log10 must be [lo, hi] with -12 <= lo "
                              f"< hi < 0, got [{lo}, {hi}]")
        if not self.targets_log10 or any(not -12.0 <= t < 0.0
                                             for t in self.targets_log10):
            raise _KeyedError("targets_log10", "targets_log10 must be a non-empty "
                              f"list of values in [-12, 0), got {list(self.targets_log10)}")
        return self


class OperationalConfig(_Model):
    """The `operational` GEO conjunction profile (docs/operational.md): days of warning, a
    CDM every few hours with a shrinking covariance, cm/s manoeuvres with real thrusters."""

    env: OperationalEnvConfig = OperationalEnvConfig()
    learned: OperationalLearnedConfig = OperationalLearnedConfig()
    seed: Seed = 4004
    events: PosInt = 10000  # evaluation events
    # threats per event: an inclusive [min, max] range, the count drawn per event
    # (1 <= min <= max <= 3); every threat of an event shares its TCA (docs/operational.md)
    n_threats: tuple[PosInt, PosInt] = (1, 1)
    chunk_events: PosInt = 1000  # events propagated together (memory ~ 25 MB per 1000)
    epoch_utc: UtcEpoch = "2025-03-01T00:00:00"  # first CDM of every event
    integration_step_s: PosFloat = 60.0  # RK4 step of the core for this profile
    # agent: a GEO satellite in a slot (slot longitude uniform), its thruster by name
    mass_kg: PosFloat = 3000.0
    thruster: str = "chemical"
    thrusters: dict[str, ThrusterConfig] = Field(default_factory=lambda: {
        "chemical": ThrusterConfig(thrust_n=10.0, isp_s=290.0),
        "electric": ThrusterConfig(thrust_n=0.165, isp_s=3500.0),
    })
    box_half_width_deg: PosFloat = 0.05  # station-keeping box, longitude and latitude
    # CDM timeline: first CDM warning_h before TCA, one every cdm_interval_h
    warning_h: PosFloat = 168.0
    cdm_interval_h: PosFloat = 8.0
    end_after_tca_h: PosFloat = 6.0  # the episode (and the box check) ends here
    collision_window_h: PosFloat = 6.0  # true closest approach searched in TCA +- this
    hbr_m: PosFloat = 20.0
    # threat geometry: relative speed at TCA log-uniform in [v_rel_min, v_rel_max]
    v_rel_min_mps: PosFloat = 1.0
    v_rel_max_mps: PosFloat = 1500.0
    # below this relative speed the 2-D (short-encounter) Pc is not trusted: an event
    # slower than it is rejected by validation (v_rel_min_mps must not be below it)
    pc2d_min_vrel_mps: PosFloat = 1.0
    # nominal miss of the first CDM: Mahalanobis radius k (first CDM's combined in-plane
    # covariance), k^2 uniform in [0, nominal_miss_sigma_max^2] (ln Pc about uniform)
    nominal_miss_sigma_max: PosFloat = 5.5
    # covariance per RTN axis: sigma(t) = floor + (first - floor) (t_to_tca / warning)^alpha
    agent_sigma_first_rtn_m: tuple[PosFloat, PosFloat, PosFloat] = (10.0, 60.0, 10.0)
    agent_sigma_floor_rtn_m: tuple[PosFloat, PosFloat, PosFloat] = (2.0, 5.0, 2.0)
    threat_sigma_first_rtn_m: tuple[PosFloat, PosFloat, PosFloat] = (40.0, 200.0, 40.0)
    threat_sigma_floor_rtn_m: tuple[PosFloat, PosFloat, PosFloat] = (5.0, 15.0, 5.0)
    sigma_alpha: PosFloat = 1.5
    # the operational rule and the thresholds every controller and metric uses
    pc_threshold: Annotated[Float, Field(gt=0, lt=1)] = 1e-4  # manoeuvre / missed event
    pc_target: Annotated[Float, Field(gt=0, lt=1)] = 1e-5  # Pc a manoeuvre must reach
    plan_margin: Annotated[Float, Field(gt=0, le=1)] = 0.9  # plan to pc_target * margin
    rule_cutoff_h: PosFloat = 24.0  # the rule decides at the last CDM at least this early
    impulsive_miss_m: PosFloat = 1000.0  # the impulsive controller's fixed in-plane miss
    solver_directions: Annotated[Int, Field(ge=8, le=720)] = 48  # in-plane search grid
    bootstrap_resamples: Annotated[Int, Field(ge=100)] = 1000

    @model_validator(mode="after")
    def _operational(self) -> OperationalConfig:
        lo, hi = self.n_threats
        if not 1 <= lo <= hi <= 3:
            raise _KeyedError("n_threats", f"n_threats must be [min, max] with 1 <= min <= "
                              f"max <= 3, got [{lo}, {hi}]")
        if self.thruster not in self.thrusters:
            raise _KeyedError("thruster", f"thruster {self.thruster!r} is not one of "
                              f"operational.thrusters ({sorted(self.thrusters)})")
        _check_range("v_rel_min_mps", self.v_rel_min_mps, self.v_rel_max_mps)
        for algo in ("ppo", "dqn"):
            x = getattr(self.learned, algo).last_chance_log10
            if x is None and getattr(self.learned, algo).last_chance_cost is not None:
                raise _KeyedError(f"learned.{algo}.last_chance_cost", "last_chance_cost is "
                                  "the cost of the burn the last chance forces: set "
                                  f"learned.{algo}.last_chance_log10 too, or leave it null")
            if x is not None and not (-12.0 <= x and 10.0 ** x < self.pc_threshold):
                raise _KeyedError(f"learned.{algo}.last_chance_log10", "last_chance_log10 "
                                  f"must be null or in [-12, log10 pc_threshold), got {x}: "
                                  f"its burn is there to clear pc_threshold "
                                  f"({self.pc_threshold})")
        if self.v_rel_min_mps < self.pc2d_min_vrel_mps:
            raise _KeyedError("v_rel_min_mps", f"v_rel_min_mps ({self.v_rel_min_mps}) is below "
                              f"pc2d_min_vrel_mps ({self.pc2d_min_vrel_mps}): slower "
                              "encounters need the 3-D Monte Carlo Pc (risk.pc3d), which "
                              "the vectorised evaluation does not run")
        for axis in range(3):
            for who in ("agent", "threat"):
                lo = getattr(self, f"{who}_sigma_floor_rtn_m")[axis]
                hi = getattr(self, f"{who}_sigma_first_rtn_m")[axis]
                if lo > hi:
                    raise _KeyedError(f"{who}_sigma_floor_rtn_m",
                                      f"{who}_sigma_floor_rtn_m[{axis}] ({lo}) exceeds "
                                      f"{who}_sigma_first_rtn_m[{axis}] ({hi})")
        if not self.pc_target < self.pc_threshold:
            raise _KeyedError("pc_target", f"pc_target ({self.pc_target}) must be below "
                              f"pc_threshold ({self.pc_threshold})")
        step = self.integration_step_s
        for key in ("cdm_interval_h", "warning_h", "end_after_tca_h", "collision_window_h"):
            n = getattr(self, key) * 3600.0 / step
            if abs(n - round(n)) > 1e-9 * max(1.0, n) or round(n) < 1:
                raise _KeyedError(key, f"{key} ({getattr(self, key)} h) must be a whole "
                                  f"multiple of integration_step_s ({step} s)")
        k = self.warning_h / self.cdm_interval_h
        if abs(k - round(k)) > 1e-9 * k or round(k) < 1:
            raise _KeyedError("cdm_interval_h", f"cdm_interval_h ({self.cdm_interval_h}) "
                              f"must divide warning_h ({self.warning_h})")
        if not self.cdm_interval_h <= self.rule_cutoff_h < self.warning_h:
            raise _KeyedError("rule_cutoff_h", f"rule_cutoff_h ({self.rule_cutoff_h}) must "
                              f"lie inside the warning window [cdm_interval_h "
                              f"({self.cdm_interval_h}), warning_h ({self.warning_h}))")
        if self.collision_window_h > min(self.end_after_tca_h, self.warning_h):
            raise _KeyedError("collision_window_h", f"collision_window_h "
                              f"({self.collision_window_h}) exceeds end_after_tca_h "
                              f"({self.end_after_tca_h}) or warning_h ({self.warning_h})")
        vs = self.learned.validation_seed
        if vs in (self.seed, self.env.seed):
            raise _KeyedError("learned.validation_seed", f"validation_seed ({vs}) is the "
                              "evaluation's (operational.seed) or the training's "
                              "(operational.env.seed) event stream: checkpoints must be chosen "
                              "on events of their own")
        return self


# --------------------------------------------------------------------------- robustness
# scenario keys a robustness variant may not override: the split settings (a variant draws
# robustness.episodes episodes of its own from seed robustness.seed + its index) and the
# blueprint folder (variant blueprints are generated on the fly, never stored)
ROBUSTNESS_FIXED_KEYS = ("train", "validation", "eval", "out_dir")
_VARIANT_NAME = re.compile(r"[a-z][a-z0-9_]{0,63}")
_FIELD_ADAPTERS: dict[tuple[type, str], Any] = {}


def _nest_overrides(value: dict, prefix: str = "") -> dict[str, Any]:
    """Dotted keys (scenario.collision.ttc_steps) and nested mappings as one nested
    mapping; a key given twice (dotted and nested) is an error naming it."""
    out: dict[str, Any] = {}
    for raw, v in value.items():
        if not isinstance(raw, str) or not all(raw.split(".")):
            raise _KeyedError(f"{prefix}{raw}", f"{raw!r} is not a dotted key such as "
                              "scenario.collision.ttc_steps")
        *parents, last = raw.split(".")
        node, path = out, prefix
        for part in parents:
            path += f"{part}."
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise _KeyedError(path[:-1], "given twice (as a value and as a mapping)")
        key = path + last
        if isinstance(v, dict):
            _merge_disjoint(node.setdefault(last, {}), _nest_overrides(v, f"{key}."), key)
        elif last in node:
            raise _KeyedError(key, "given twice (as a dotted key and inside a mapping)")
        else:
            node[last] = v
    return out


def _merge_disjoint(into: Any, tree: dict, key: str) -> None:
    if not isinstance(into, dict):
        raise _KeyedError(key, "given twice (as a value and as a mapping)")
    for k, v in tree.items():
        if k not in into:
            into[k] = v
        elif isinstance(v, dict):
            _merge_disjoint(into[k], v, f"{key}.{k}")
        else:
            raise _KeyedError(f"{key}.{k}", "given twice (as a dotted key and inside a "
                              "mapping)")


def _field_adapter(model: type[BaseModel], name: str) -> Any:
    """A validator of one field of `model` on its own (its type and constraints)."""
    from pydantic import TypeAdapter

    key = (model, name)
    if key not in _FIELD_ADAPTERS:
        fi = model.model_fields[name]
        tp = Annotated[(fi.annotation, *fi.metadata)] if fi.metadata else fi.annotation
        _FIELD_ADAPTERS[key] = TypeAdapter(tp)
    return _FIELD_ADAPTERS[key]


def _check_override_leaves(model: type[BaseModel], tree: dict, path: str) -> None:
    """Every key of `tree` is a field of `model` and every value passes that field's own
    type and constraints (ranges: lower <= upper); model-wide checks need the base
    scenario and run in RobustnessConfig.variant_scenario."""
    for k, v in tree.items():
        key = f"{path}.{k}"
        fi = model.model_fields.get(k)
        if fi is None:
            raise _KeyedError(key, f"unknown key (not a field of {path}; check the spelling)")
        ann = fi.annotation
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            if not isinstance(v, dict):
                raise _KeyedError(key, f"must be a mapping of {path}.{k} keys (got {v!r})")
            _check_override_leaves(ann, v, key)
            continue
        try:
            got = _field_adapter(model, k).validate_python(v)
        except ValidationError as err:
            e = err.errors()[0]
            sub = ".".join(str(p) for p in e["loc"])
            cause = (e.get("ctx") or {}).get("error")
            msg = str(cause) if e["type"] == "value_error" and cause is not None else e["msg"]
            raise _KeyedError(f"{key}.{sub}" if sub else key, f"{msg} (got {v!r})") from None
        if isinstance(got, tuple) and len(got) == 2 and all(
                isinstance(x, int | float) for x in got):
            _check_range(key, *got)  # every pair of numbers in the scenario is a range


class RobustnessVariant(_Model):
    """One variant of the scenario distribution (satavoid.evaluation.robustness): the
    scenario keys it changes, as dotted keys (`scenario.collision.ttc_steps: [6, 9]`) or
    nested mappings (stored nested); no override: the trained distribution itself."""

    description: str = ""
    overrides: dict[str, Any] = Field(default_factory=dict)

    @field_validator("overrides", mode="before")
    @classmethod
    def _overrides(cls, value: Any) -> dict[str, Any]:
        if not isinstance(value, dict):
            raise ValueError("must be a mapping of dotted scenario keys to values, e.g. "
                             "{scenario.collision.ttc_steps: [6, 9]}")
        tree = _nest_overrides(value)
        for k, v in tree.items():
            if k != "scenario":
                raise _KeyedError(k, "a robustness variant overrides scenario.* keys only "
                                  "(the distribution its episodes are drawn from)")
            if not isinstance(v, dict):
                raise _KeyedError(k, f"must be a mapping of scenario keys (got {v!r})")
            for fixed in ROBUSTNESS_FIXED_KEYS:
                if fixed in v:
                    raise _KeyedError(f"scenario.{fixed}", "not overridable: a variant "
                                      "draws robustness.episodes episodes of its own from "
                                      "seed robustness.seed + its index, generated on the "
                                      "fly (nothing is stored)")
            _check_override_leaves(ScenarioConfig, v, "scenario")
        return tree


class RobustnessConfig(_Model):
    """The robustness suite of the paper profile (docs/robustness.md): every controller of
    evaluation.controllers on `episodes` fresh episodes of each variant."""

    seed: Seed = 5005  # variant k (its position in `variants`) draws from seed + k
    episodes: PosInt = 200
    # acceptance target (reported, never enforced): PPO's no-collision rate at most this
    # many percentage points below the optimal baseline's, on every variant
    acceptance_tolerance_pp: NonNegFloat = 2.0
    variants: dict[str, RobustnessVariant] = Field(default_factory=lambda: {
        "nominal": RobustnessVariant(description="the trained distribution (reference)"),
        "short_warning": RobustnessVariant(
            description="a short warning, TCA 6-9 control steps ahead (eval episodes 18-22, "
                        "training draws 4-22)",
            overrides={"scenario.collision.ttc_steps": [6, 9]}),
        "long_warning": RobustnessVariant(
            description="a long warning, TCA 60-90 control steps ahead, beyond the trained 4-22",
            overrides={"scenario.collision.ttc_steps": [60, 90]}),
        "two_three_threats": RobustnessVariant(
            description="two or three collision-course objects",
            overrides={"scenario.collision.n_threats": [2, 3]}),
        "fast_debris": RobustnessVariant(
            description="relative speeds beyond the trained range",
            overrides={"scenario.relative_speed_mps": [1500.0, 3000.0]}),
        "crowded": RobustnessVariant(
            description="many more background objects",
            overrides={"scenario.n_debris": [80, 100]}),
        "other_epoch_slot": RobustnessVariant(
            description="another epoch and a slot-longitude band",
            overrides={"scenario.epoch_utc": "2027-06-01T00:00:00",
                       "scenario.epoch_spread_days": 30.0,
                       "scenario.slot_longitude_deg": [60.0, 90.0]}),
    })

    @model_validator(mode="after")
    def _names(self) -> RobustnessConfig:
        if not self.variants:
            raise _KeyedError("variants", "at least one variant is needed")
        for name in self.variants:
            if not _VARIANT_NAME.fullmatch(name):
                raise _KeyedError(f"variants.{name}", f"variant name {name!r} must be "
                                  "lower-case letters, digits and _ (it labels blueprints, "
                                  "tables and figures)")
        if self.seed + len(self.variants) > 2**63:
            raise _KeyedError("seed", "seed + the number of variants passes 2**63")
        return self

    def variant_seed(self, name: str) -> int:
        """The blueprint seed of variant `name`: seed + its position in `variants`."""
        return self.seed + list(self.variants).index(name)

    def variant_scenario(self, name: str, scenario: ScenarioConfig,
                         env: EnvConfig) -> ScenarioConfig:
        """`scenario` with variant `name`'s overrides, validated as params.yaml's scenario
        is, plus what an evaluation episode needs (TCA inside the episode, every object in
        the observation) and a seed no split uses. ConfigError naming the key, e.g.
        robustness.variants.fast_debris.overrides.scenario.relative_speed_mps."""
        if name not in self.variants:
            raise ConfigError(f"robustness.variants: no variant {name!r} (variants: "
                              f"{', '.join(self.variants)})")
        at = f"robustness.variants.{name}.overrides.scenario"

        def fail(key: str, msg: str) -> ConfigError:
            return ConfigError(f"invalid robustness variant {name!r}:\n  {at}.{key}: {msg}")

        seed = self.variant_seed(name)
        splits = {s: getattr(scenario, s).seed for s in ("train", "validation", "eval")}
        for split, s in splits.items():
            if s == seed:
                raise ConfigError(
                    f"invalid robustness variant {name!r}:\n  robustness.seed: variant "
                    f"{name!r} draws from seed {self.seed} + {seed - self.seed} = {seed}, "
                    f"the seed of scenario.{split}: pick a robustness.seed whose "
                    f"{len(self.variants)} variant seeds miss {sorted(splits.values())}")
        tree = _merge_over(scenario.model_dump(mode="json"),
                           self.variants[name].overrides.get("scenario", {}))
        try:
            sc = ScenarioConfig.model_validate(tree)
        except ValidationError as err:
            e = err.errors()[0]
            key = ".".join(str(p) for p in e["loc"])
            cause = (e.get("ctx") or {}).get("error")
            msg = str(cause) if e["type"] == "value_error" and cause is not None else e["msg"]
            if isinstance(cause, _KeyedError):
                key = f"{key}.{cause.key}" if key else cause.key
            raise fail(key or "<scenario>", msg) from None
        ttc_hi = sc.collision.ttc_steps[1]
        if ttc_hi >= env.max_steps:
            raise fail("collision.ttc_steps", f"a threat's closest approach falls inside "
                       f"control step k, k up to {ttc_hi}, which must be below env.max_steps "
                       f"({env.max_steps}): the encounter would fall at or past the end of "
                       "the episode")
        if sc.max_debris > env.obs_debris:
            raise fail("max_debris", f"max_debris ({sc.max_debris}) exceeds env.obs_debris "
                       f"({env.obs_debris}): the observation could not hold every debris")
        return sc


def _merge_over(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        out[k] = (_merge_over(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict)
                  else v)
    return out


class Params(_Model):
    # the folder relative paths in these params resolve against (Params.path): the folder of
    # the params file they were loaded from, so a stage run from another folder still reads
    # and writes the project's data; None (params from a dict): the working directory
    _root: Path | None = PrivateAttr(default=None)

    # the scenario profile these params describe: the key of the headline metrics
    # (reports/headline.json), so `dvc metrics diff` never compares one profile with another
    profile: Literal["paper", "smoke"] = "paper"
    seed: Seed = 20260101
    physics: PhysicsConfig = PhysicsConfig()
    tle: TleConfig = TleConfig()
    scenario: ScenarioConfig = ScenarioConfig()
    env: EnvConfig = EnvConfig()
    reward: RewardConfig = RewardConfig()
    controllers: ControllersConfig = ControllersConfig()
    training: TrainingConfig = TrainingConfig()
    evaluation: EvaluationConfig = EvaluationConfig()
    tracking: TrackingConfig = TrackingConfig()
    report: ReportConfig = ReportConfig()
    risk: RiskConfig = RiskConfig()
    operational: OperationalConfig = OperationalConfig()
    robustness: RobustnessConfig = RobustnessConfig()

    @model_validator(mode="after")
    def _cross(self) -> Params:
        if self.env.relative_slots is not None and self.env.relative_slots > self.env.obs_debris:
            raise _KeyedError("env.relative_slots",
                              f"env.relative_slots ({self.env.relative_slots}) exceeds "
                              f"env.obs_debris ({self.env.obs_debris})")
        if self.scenario.max_debris > self.env.obs_debris:
            raise _KeyedError(
                "scenario.max_debris",
                f"scenario.max_debris ({self.scenario.max_debris}) exceeds env.obs_debris "
                f"({self.env.obs_debris}): the observation could not hold every debris"
            )
        # a threat's closest approach falls inside control step k, k <= ttc_steps[1]
        # (scenario generator): it must come before the episode ends, in every episode kind
        ttc_hi = self.scenario.collision.ttc_steps[1]
        why = ("a threat's closest approach falls inside control step k, k up to "
               f"scenario.collision.ttc_steps[1] = {ttc_hi}")
        if ttc_hi >= self.env.max_steps:
            raise _KeyedError(
                "scenario.collision.ttc_steps",
                f"{why}, which must be below env.max_steps ({self.env.max_steps}): the "
                "encounter would fall at or past the end of the episode")
        for i, st in enumerate(self.training.curriculum):
            if st.ttc_steps is None:
                continue
            for name, n in [("env.max_steps", self.env.max_steps)] + [
                    (f"training.{a}.max_episode_steps", getattr(self.training, a).max_episode_steps)
                    for a in ("ppo", "dqn")]:
                if n is not None and st.ttc_steps[1] >= n:
                    raise _KeyedError(
                        f"training.curriculum.{i}.ttc_steps",
                        f"curriculum stage {st.name!r}: ttc_steps[1] = {st.ttc_steps[1]} must "
                        f"be below {name} ({n}): its encounters would fall at or past the "
                        "end of the training episodes")
        for algo in ("ppo", "dqn"):
            n = getattr(self.training, algo).max_episode_steps
            if n is not None and ttc_hi >= n:
                raise _KeyedError(
                    "scenario.collision.ttc_steps",
                    f"{why}, which must be below training.{algo}.max_episode_steps ({n}): "
                    f"{algo} training episodes would end before the encounter, so training "
                    "would never see one")
        for key, reads in (("threat_gate", "the top threat"),
                           ("urgency_tca_s", "the top threat's time to closest approach")):
            if getattr(self.training.ppo, key) is not None and self.env.observation != "relative":
                raise _KeyedError(
                    f"training.ppo.{key}",
                    f"training.ppo.{key} reads {reads} from the `relative` observation; "
                    f"env.observation is {self.env.observation!r}")
        if self.training.ppo.encounter_plane and (self.env.observation != "relative"
                                                  or self.physics.thrust_frame != "rtn"):
            raise _KeyedError(
                "training.ppo.encounter_plane",
                "training.ppo.encounter_plane reads the top threat's relative velocity from the "
                "`relative` observation, in the RTN frame the throttle must share; env."
                f"observation is {self.env.observation!r}, physics.thrust_frame "
                f"{self.physics.thrust_frame!r}")
        ev = self.evaluation.episodes
        if ev is not None and ev > self.scenario.eval.episodes:
            raise _KeyedError(
                "evaluation.episodes",
                f"evaluation.episodes ({ev}) exceeds the eval split, scenario.eval.episodes "
                f"({self.scenario.eval.episodes}): evaluation would silently run fewer")
        return self

    @property
    def root(self) -> Path:
        """The folder relative paths resolve against (see `path`)."""
        return self._root if self._root is not None else Path.cwd()

    def with_root(self, root: str | Path | None) -> Params:
        """A copy whose relative paths resolve against `root`."""
        out = self.model_copy()
        out._root = None if root is None else Path(root).resolve()
        return out

    def path(self, p: str | Path) -> Path:
        """`p` (a path from these params) as an absolute path: relative paths are taken
        from the params file's folder, the project root, not the working directory."""
        p = Path(p)
        return p if p.is_absolute() else self.root / p

    def ephemeris(self) -> str:
        """physics.ephemeris as `satavoid.astro.ephemeris` takes it: 'builtin', or the
        kernel file's absolute path (a relative one is taken from `root`, as at load)."""
        value = self.physics.ephemeris
        return value if value == "builtin" else str(self.path(value).resolve())

    def training_episode_steps(self, algo: Literal["ppo", "dqn"]) -> int:
        """Length of `algo`'s training episodes: training.<algo>.max_episode_steps, capped
        at env.max_steps (a training episode never outlasts the blueprint's horizon)."""
        n = getattr(self.training, algo).max_episode_steps
        return self.env.max_steps if n is None else min(n, self.env.max_steps)

    def hash(self, keys: tuple[str, ...] | None = None) -> str:
        """Stable short hash of the resolved params (for MLflow tags and reports).

        With `keys` (dotted paths such as "scenario" or "env.max_steps"), only those
        entries count, so an output that depends on part of the params (the blueprints)
        does not change when an unrelated knob does. An unknown key is an error."""
        full = self.model_dump(mode="json")
        _drop_unhashed_off(self, full)
        if keys is not None:
            sub: dict[str, Any] = {}
            for key in keys:
                node: Any = full
                for part in key.split("."):
                    if not isinstance(node, dict) or part not in node:
                        raise KeyError(f"params have no key {key!r}")
                    node = node[part]
                sub[key] = node
            full = sub
        blob = json.dumps(full, sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()[:16]

    def flat(self) -> dict[str, Any]:
        """Flattened {dotted.key: value} view, for MLflow params."""
        out: dict[str, Any] = {}

        def walk(prefix: str, obj: Any) -> None:
            if isinstance(obj, dict):
                for k, v in obj.items():
                    walk(f"{prefix}.{k}" if prefix else str(k), v)
            else:
                out[prefix] = obj

        walk("", self.model_dump(mode="json"))
        return out


def _format_error(err: ValidationError, source: str) -> str:
    lines = [f"invalid parameters in {source}:"]
    for e in err.errors():
        key = ".".join(str(p) for p in e["loc"])
        msg = e["msg"]
        got = f" (got {e.get('input')!r})"
        cause = (e.get("ctx") or {}).get("error")
        if e["type"] == "extra_forbidden":
            msg = "unknown key (not part of the schema; check the spelling)"
        elif e["type"] == "value_error" and cause is not None:
            msg = str(cause)
            if isinstance(cause, _KeyedError):
                key = f"{key}.{cause.key}" if key else cause.key
            if isinstance(e.get("input"), dict) or repr(e.get("input")) in msg:
                got = ""  # a model validator's (the input is the model), or said already
        lines.append(f"  {key or '<root>'}: {msg}{got}"[:600])
    return "\n".join(lines)


def validate_section(model: type[BaseModel], data: dict[str, Any], prefix: str):
    """`model` validated from `data` (one section of the params, e.g. operational.env, built
    in code): ConfigError naming `prefix`.<key> for every bad or unknown key."""
    try:
        return model.model_validate(data)
    except ValidationError as err:
        msg = _format_error(err, prefix).splitlines()
        raise ConfigError("\n".join([msg[0]] + [f"  {prefix}.{x.strip()}" for x in msg[1:]])
                          ) from None


def _yaml_problem(err: yaml.YAMLError, path: Path) -> str:
    if isinstance(err, yaml.MarkedYAMLError) and err.problem_mark is not None:
        mark = err.problem_mark
        what = err.problem or "invalid YAML"
        if err.context:
            what += f" ({err.context})"
        return (f"{path}:{mark.line + 1}:{mark.column + 1}: YAML syntax error at line "
                f"{mark.line + 1}, column {mark.column + 1}: {what}")
    return f"{path}: YAML syntax error: {err}"


def _check_unique_keys(root: yaml.Node, path: Path) -> None:
    """ConfigError on a mapping key given twice (YAML loaders keep the last silently)."""
    seen: set[int] = set()

    def walk(node: yaml.Node, prefix: str) -> None:
        if id(node) in seen:  # an alias of a node already checked
            return
        seen.add(id(node))
        if isinstance(node, yaml.MappingNode):
            first: dict[tuple[str, str], int] = {}
            for key_node, value_node in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":  # `<<: *base` may override
                    walk(value_node, prefix)
                    continue
                name = key_node.value if isinstance(key_node, yaml.ScalarNode) else "?"
                line = key_node.start_mark.line + 1
                dotted = f"{prefix}.{name}" if prefix else str(name)
                if isinstance(key_node, yaml.ScalarNode):
                    ident = (key_node.tag, key_node.value)
                    if ident in first:
                        raise ConfigError(
                            f"{path}:{line}: duplicate key {name!r} ({dotted}), first given at "
                            f"line {first[ident]}: YAML would silently keep only the last one")
                    first[ident] = line
                walk(value_node, dotted)
        elif isinstance(node, yaml.SequenceNode):
            for i, item in enumerate(node.value):
                walk(item, f"{prefix}.{i}" if prefix else str(i))

    walk(root, "")


def read_yaml(path: str | Path) -> Any:
    """The YAML document in `path` (safe loader, None when empty). A syntax error or a
    repeated mapping key is a ConfigError naming the file and the line."""
    p = Path(path)
    text = p.read_text()
    try:
        node = yaml.compose(text, Loader=yaml.SafeLoader)
        if node is not None:
            _check_unique_keys(node, p)
        return yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise ConfigError(_yaml_problem(err, p)) from None


def parse_params(data: dict[str, Any] | None, source: str = "<dict>",
                 root: str | Path | None = None) -> Params:
    """Validate `data` (the params file's mapping). `root`: the folder relative paths are
    checked against (physics.ephemeris); None: the working directory."""
    if data is None:
        raise ConfigError(f"{source}: the parameters are empty (an empty or comment-only "
                          "params file); write them out (see the repo's params.yaml)")
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: top level must be a mapping of keys to values, got "
                          f"{type(data).__name__}")
    context = {"root": Path(root).resolve() if root is not None else None}
    try:
        return Params.model_validate(data, context=context)
    except ValidationError as err:
        raise ConfigError(_format_error(err, source)) from None


def default_params_file() -> Path:
    """The file `load_params()` reads: ./params.yaml (the working directory's) if present,
    else the source checkout's params.yaml when running from one, else the defaults
    packaged with satavoid (PACKAGED_PARAMS)."""
    local = Path.cwd() / "params.yaml"
    if local.is_file():
        return local
    return CHECKOUT_PARAMS if CHECKOUT_PARAMS is not None else PACKAGED_PARAMS


def load_params(path: str | Path | None = None) -> Params:
    """Load and validate a params file (default: `default_params_file()`).

    Relative paths in the params resolve against the file's folder (Params.path), except
    for the packaged defaults: theirs resolve against the working directory at load, so an
    installed package never reads or writes inside its own folder."""
    p = Path(path) if path is not None else default_params_file()
    if not p.is_file():
        raise ConfigError(f"params file not found: {p}"
                          + (" (not a file)" if p.exists() else ""))
    data = read_yaml(p)
    if data is None:
        raise ConfigError(f"{p}: the params file is empty (or only comments); write the "
                          "parameters out (see the repo's params.yaml)")
    root = Path.cwd() if p.resolve() == PACKAGED_PARAMS else p.resolve().parent
    return parse_params(data, str(p), root=root).with_root(root)


def resolve_params(params: Params | str | Path | None = None) -> Params:
    """`params` as a Params, for every API that takes params: a Params is returned as it
    is, a path (str or path-like) is loaded with `load_params`, None loads the defaults
    (`load_params()`: ./params.yaml, the checkout's, or the packaged ones)."""
    if isinstance(params, Params):
        return params
    if params is None or isinstance(params, str) or hasattr(params, "__fspath__"):
        return load_params(params)
    raise TypeError(f"params must be a Params, a params file path or None, got "
                    f"{type(params).__name__} (for a mapping of values use "
                    "satavoid.config.parse_params)")
