"""params.yaml schema: frozen pydantic models, unknown keys forbidden.

`load_params()` is the only way code reads params.yaml. Any unknown, mistyped or
out-of-range key stops with a `ConfigError` whose message names the dotted key path.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

REPO_ROOT = Path(__file__).resolve().parents[2]
DEFAULT_PARAMS = REPO_ROOT / "params.yaml"

PosFloat = Annotated[float, Field(gt=0)]
NonNegFloat = Annotated[float, Field(ge=0)]
Prob = Annotated[float, Field(ge=0, le=1)]
PosInt = Annotated[int, Field(gt=0)]
NonNegInt = Annotated[int, Field(ge=0)]
Seed = Annotated[int, Field(ge=0, lt=2**63)]


class ConfigError(ValueError):
    """A params.yaml problem; the message names the offending key."""


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)


def _check_range(name: str, lo: float, hi: float) -> None:
    if lo > hi:
        raise ValueError(f"{name}: lower bound {lo} exceeds upper bound {hi}")


# --------------------------------------------------------------------------- physics
class PhysicsConfig(_Model):
    integrator: Literal["rk4", "semi_implicit_euler"] = "rk4"
    integration_step_s: PosFloat = 10.0
    control_interval_s: PosFloat = 10.0
    j2: bool = True
    sun: bool = True
    moon: bool = True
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
            raise ValueError(
                "control_interval_s must be a whole multiple of integration_step_s "
                f"(got {self.control_interval_s} / {self.integration_step_s})"
            )
        return self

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
    offline: bool = False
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
    synthetic_epoch_utc: str = "2024-12-03T00:00:00"  # newest epoch of the synthetic catalog
    # GEO-regime classifier (satavoid.astro.tle.geo_mask), used to cut the snapshot's
    # active.tle down to the `geo` group: mean motion in [lo, hi] rev/day, eccentricity
    # below the maximum, inclination up to the maximum (180: IGSO ring crossers included).
    geo_mean_motion_rev_per_day: tuple[PosFloat, PosFloat] = (0.9, 1.1)
    geo_max_eccentricity: Annotated[float, Field(gt=0, le=1)] = 0.1
    geo_max_inclination_deg: Annotated[float, Field(gt=0, le=180)] = 180.0
    out_dir: str = "data/raw/tle"

    @model_validator(mode="after")
    def _tle_ranges(self) -> TleConfig:
        _check_range("geo_mean_motion_rev_per_day", *self.geo_mean_motion_rev_per_day)
        if len(set(self.groups)) != len(self.groups):
            raise ValueError(f"groups must not repeat (got {list(self.groups)})")
        from datetime import datetime

        try:
            datetime.fromisoformat(self.synthetic_epoch_utc)
        except ValueError:
            raise ValueError(
                f"synthetic_epoch_utc must be an ISO date-time (got {self.synthetic_epoch_utc!r})"
            ) from None
        return self


# --------------------------------------------------------------------------- scenarios
class SplitConfig(_Model):
    seed: Seed
    episodes: PosInt


class CollisionConfig(_Model):
    probability: Prob = 1.0
    guarantee: bool = False
    n_threats: tuple[PosInt, PosInt] = (1, 1)
    ttc_steps: tuple[PosInt, PosInt] = (18, 22)
    miss_fraction: tuple[NonNegFloat, NonNegFloat] = (0.0, 0.5)
    max_redraws: PosInt = 50

    @model_validator(mode="after")
    def _ranges(self) -> CollisionConfig:
        _check_range("n_threats", *self.n_threats)
        _check_range("ttc_steps", *self.ttc_steps)
        _check_range("miss_fraction", *self.miss_fraction)
        if self.miss_fraction[1] >= 1.0:
            raise ValueError("miss_fraction must stay below 1 (a fraction of r_eff)")
        return self


class ScenarioConfig(_Model):
    source: Literal["synthetic", "tle"] = "synthetic"
    epoch_utc: str = "2024-12-03T00:00:00"
    epoch_spread_days: NonNegFloat = 365.0
    slot_longitude_deg: tuple[float, float] = (-180.0, 180.0)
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
            raise ValueError(f"n_debris upper bound {self.n_debris[1]} exceeds max_debris")
        if self.agent_fuel_kg >= self.agent_mass_kg:
            raise ValueError("agent_fuel_kg must be below agent_mass_kg (wet mass)")
        seeds = {self.train.seed, self.validation.seed, self.eval.seed}
        if len(seeds) != 3:
            raise ValueError("train, validation and eval split seeds must differ")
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
    relative_slots: PosInt | None = None
    station_keeping_tolerance_m: PosFloat = 50_000.0
    threat_horizon_s: PosFloat = 3600.0  # observation: approaching objects ranked by miss
    position_scale_m: PosFloat = 100_000.0
    velocity_scale_mps: PosFloat = 1000.0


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


# --------------------------------------------------------------------------- controllers
class RuleBasedConfig(_Model):
    alpha_d: float = 3.0
    alpha_tau: float = 2.5
    tau_crit_s: PosFloat = 240.0
    beta: float = 0.35
    trigger_distance_factor: PosFloat = 4.0


class ImpulsiveConfig(_Model):
    horizon_s: PosFloat = 600.0
    clearance_factor: PosFloat = 2.0
    min_time_s: PosFloat = 10.0


class OptimalConfig(_Model):
    # planned closest approach = clearance_factor * r_eff: the smallest factor measured to
    # keep >= 99.5% success on the eval split (1.0001: 100%, 6 mm at r_eff = 60 m; 1.0: 50%,
    # the plan lands on the threshold itself), docs/optimal.md
    clearance_factor: Annotated[float, Field(ge=1.0)] = 1.0001
    fd_step_mps: PosFloat = 1e-3  # finite-difference delta-v for the state-transition block
    max_iterations: PosInt = 20  # burn-schedule fixed point + simulated-feasibility corrections
    replan: bool = False  # re-plan when a new object comes on a collision course
    replan_horizon_s: PosFloat = 600.0  # screening horizon of the re-plan trigger
    bound_margin: Annotated[float, Field(ge=0, lt=1)] = 1e-3  # dv_bound_mps *= (1 - margin)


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


class PPOConfig(_Model):
    total_timesteps: PosInt = 1_000_000
    n_envs: PosInt = 8
    net_arch: tuple[PosInt, ...] = (256, 256, 128)
    n_steps: PosInt = 2048
    batch_size: PosInt = 256
    n_epochs: PosInt = 10
    learning_rate: PosFloat = 3e-4
    ent_coef: NonNegFloat = 0.01
    vf_coef: NonNegFloat = 0.5
    max_grad_norm: PosFloat = 0.5
    gamma: Annotated[float, Field(gt=0, le=1)] = 0.995
    gae_lambda: Annotated[float, Field(gt=0, le=1)] = 0.95
    clip_range: PosFloat = 0.2
    target_kl: PosFloat | None = 0.01
    log_std_init: float = 0.0  # SB3's default (the paper does not say)
    # action head: per-component deadband of the throttle (satavoid.env.action); 0 = paper
    action_deadband: Annotated[float, Field(ge=0, lt=1)] = 0.0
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


class DQNConfig(_Model):
    total_timesteps: PosInt = 1_000_000
    n_envs: PosInt = 8
    net_arch: tuple[PosInt, ...] = (64, 64)
    a0: Annotated[float, Field(gt=0, le=1)] = 1.0
    learning_rate: PosFloat = 3e-4
    buffer_size: PosInt = 200_000
    learning_starts: NonNegInt = 10_000
    batch_size: PosInt = 256
    gamma: Annotated[float, Field(gt=0, le=1)] = 0.995
    train_freq: PosInt = 4
    gradient_steps: PosInt = 1
    target_update_interval: PosInt = 10_000
    exploration_fraction: Prob = 0.1
    exploration_final_eps: Prob = 0.05
    max_grad_norm: PosFloat = 0.5
    # as training.ppo.max_episode_steps (Params.training_episode_steps); DQN did worse with
    # 200-step episodes than with env.max_steps
    max_episode_steps: PosInt | None = None
    seed: Seed = 11
    log_every_steps: PosInt = 10_000  # progress.csv / MLflow row interval (PPO: every rollout)


class TrainingConfig(_Model):
    curriculum: tuple[CurriculumStage, ...] = (
        CurriculumStage(name="basic", steps=250_000, collision_probability=0.4,
                        debris_radius_m=25.0),
        CurriculumStage(name="intermediate", steps=350_000, collision_probability=0.6,
                        debris_radius_m=50.0),
        CurriculumStage(name="advanced", steps=400_000, collision_probability=1.0,
                        debris_radius_m=100.0),
    )
    eval_every_steps: PosInt = 20_000
    # the learner sees reward * reward_scale (returns of O(1e3) leave PPO's value head with
    # explained variance 0); logged rewards and metrics stay unscaled
    reward_scale: PosFloat = 0.01
    validation_episodes: PosInt = 50
    torch_threads: PosInt = 1
    use_checkpoint: Literal["best", "final"] = "best"
    tensorboard: bool = False
    # per-env scenario streams (env seed, rank); None: scenario.train.seed
    env_seed: Seed | None = None
    # resume checkpoints (model, env, RNG, callbacks; DQN: replay buffer) every this many
    # steps, into <cache_dir>/<algo>/ (relative to the working directory, never a DVC out)
    checkpoint_every_steps: PosInt = 100_000
    cache_dir: str = ".cache/train"
    ppo: PPOConfig = PPOConfig()
    dqn: DQNConfig = DQNConfig()


# --------------------------------------------------------------------------- evaluation
CONTROLLER_KEYS = ("ppo", "dqn", "rule_based", "impulsive", "no_action", "optimal")


class EvaluationConfig(_Model):
    controllers: tuple[Literal["ppo", "dqn", "rule_based", "impulsive", "no_action",
                               "optimal"], ...] = CONTROLLER_KEYS
    episodes: PosInt | None = None  # None: the whole eval split
    batch_size: PosInt = 250
    telemetry: bool = True
    row_group_rows: PosInt = 200_000
    require_models: bool = False  # False: a missing ppo/dqn model is skipped with a notice
    models_dir: str = "models"


class TrackingConfig(_Model):
    tracking_uri: str | None = None  # None: $MLFLOW_TRACKING_URI, else sqlite at repo root
    experiment_name: str = "satavoid"


class ReportConfig(_Model):
    dpi: Annotated[int, Field(ge=150)] = 150
    sample_episodes: PosInt = 3


class Params(_Model):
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

    @model_validator(mode="after")
    def _cross(self) -> Params:
        if self.env.relative_slots is not None and self.env.relative_slots > self.env.obs_debris:
            raise ValueError(f"env.relative_slots ({self.env.relative_slots}) exceeds "
                             f"env.obs_debris ({self.env.obs_debris})")
        if self.scenario.max_debris > self.env.obs_debris:
            raise ValueError(
                f"scenario.max_debris ({self.scenario.max_debris}) exceeds env.obs_debris "
                f"({self.env.obs_debris}): the observation could not hold every debris"
            )
        return self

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
        key = ".".join(str(p) for p in e["loc"]) or "<root>"
        msg = e["msg"]
        if e["type"] == "extra_forbidden":
            msg = "unknown key (not part of the schema; check the spelling)"
        lines.append(f"  {key}: {msg} (got {e.get('input')!r})"[:400])
    return "\n".join(lines)


def parse_params(data: dict[str, Any] | None, source: str = "<dict>") -> Params:
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: top level must be a mapping, got {type(data).__name__}")
    try:
        return Params.model_validate(data)
    except ValidationError as err:
        raise ConfigError(_format_error(err, source)) from None


def load_params(path: str | Path | None = None) -> Params:
    """Load and validate params.yaml (default: the repo's)."""
    p = Path(path) if path is not None else Path.cwd() / "params.yaml"
    if path is None and not p.exists():
        p = DEFAULT_PARAMS
    if not p.exists():
        raise ConfigError(f"params file not found: {p}")
    with p.open() as fh:
        data = yaml.safe_load(fh)
    return parse_params(data, str(p))
