"""The sweep file: which params, which overrides, which seeds; the trials it expands to.

A sweep file (YAML, docs/sweeps.md) is validated key by key: every problem is a ConfigError
naming the file and the dotted key. Each trial's params are the base params file (plus an
optional profile, deep-merged as `satavoid apply-profile` does), the sweep's `set`, the
setting's overrides and the seed (training.ppo.seed and training.dqn.seed), validated like a
params file. The trial id is a hash of the sweep name, the trial's resolved params (without
the `tracking` section, which changes where results are recorded, never what they are), the
algorithms and the seed: the same trial always gets the same id, on any machine.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from satavoid.config import ConfigError, Params, parse_params, read_yaml

ALGORITHMS = ("ppo", "dqn")
CLASSICAL = ("rule_based", "impulsive", "no_action", "optimal")
EVAL_SPLITS = ("eval",)  # satavoid.evaluation.evaluate.run reads the eval split
METRICS = ("mission_success_rate", "success_rate", "avg_delta_v_mps", "dv_efficiency")
KEYS = (
    "name",
    "description",
    "base_params",
    "profile",
    "set",
    "algorithms",
    "seeds",
    "settings",
    "grid",
    "controllers",
    "eval_split",
    "episodes",
    "telemetry",
    "reference",
    "metrics",
    "experiment",
    "out_dir",
    "report_dir",
    "resources",
    "max_retries",
    "bootstrap_reps",
)
NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$")


@dataclass(frozen=True)
class Trial:
    """One (setting, seed): train every algorithm, then evaluate every controller."""

    trial_id: str
    setting: str
    seed: int
    overrides: dict[str, Any]  # the setting's dotted overrides
    params_data: dict[str, Any]  # the trial's params mapping (validated)
    root: str  # the folder relative paths of the params resolve against

    def params(self) -> Params:
        return parse_params(self.params_data, f"trial {self.trial_id}", root=self.root).with_root(
            self.root
        )


@dataclass(frozen=True)
class SweepSpec:
    path: Path
    name: str
    description: str
    base_params: Path
    profile: Path | None
    common: dict[str, Any]
    algorithms: tuple[str, ...]
    seeds: tuple[int, ...]
    settings: tuple[tuple[str, dict[str, Any]], ...]  # (name, dotted overrides)
    controllers: tuple[str, ...]
    eval_split: str
    episodes: int | None
    telemetry: bool
    reference: str
    metrics: tuple[str, ...]
    experiment: str
    out_dir: Path
    report_dir: Path
    num_cpus: float
    max_retries: int
    bootstrap_reps: int
    root: Path = field(default=Path("."))  # the base params' folder (the project root)
    trials: tuple[Trial, ...] = ()

    def trial(self, trial_id: str) -> Trial:
        for t in self.trials:
            if t.trial_id == trial_id:
                return t
        raise KeyError(trial_id)


def _err(path: Path, key: str, msg: str) -> ConfigError:
    return ConfigError(f"{path}: {key}: {msg}")


def set_dotted(data: dict, key: str, value: Any, where: str) -> None:
    """data[a][b][c] = value for key "a.b.c" (mappings created on the way)."""
    node: Any = data
    *parents, last = key.split(".")
    if not key or any(not p for p in key.split(".")):
        raise ConfigError(f"{where}: {key!r} is not a dotted key such as training.ppo.seed")
    for i, p in enumerate(parents):
        node = node.setdefault(p, {})
        if not isinstance(node, dict):
            raise ConfigError(
                f"{where}: {'.'.join(parents[: i + 1])} is not a mapping (setting {key})"
            )
    node[last] = value


def _dotted_map(path: Path, key: str, value: Any) -> dict[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise _err(
            path,
            key,
            f"must be a mapping of dotted params keys to values, got {type(value).__name__}",
        )
    for k in value:
        if not isinstance(k, str) or not k or any(not p for p in k.split(".")):
            raise _err(path, f"{key}.{k}", "not a dotted params key (e.g. training.ppo.seed)")
    return dict(value)


def _str_list(path: Path, key: str, value: Any, allowed: tuple[str, ...]) -> tuple[str, ...]:
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list) or not value:
        raise _err(path, key, f"must be a non-empty list of {', '.join(allowed)}")
    for v in value:
        if v not in allowed:
            raise _err(path, key, f"{v!r} is not one of {', '.join(allowed)}")
    if len(set(value)) != len(value):
        raise _err(path, key, f"lists an entry more than once ({value})")
    return tuple(value)


def _setting_name(overrides: dict[str, Any]) -> str:
    parts = [
        f"{k.rsplit('.', 1)[-1]}={json.dumps(v, sort_keys=True)}" for k, v in overrides.items()
    ]
    return ",".join(parts) or "base"


def _settings(path: Path, data: dict) -> tuple[tuple[str, dict[str, Any]], ...]:
    settings, grid = data.get("settings"), data.get("grid")
    if settings is not None and grid is not None:
        raise _err(path, "grid", "give either settings (a list) or grid (a product), not both")
    out: list[tuple[str, dict[str, Any]]] = []
    if grid is not None:
        g = _dotted_map(path, "grid", grid)
        if not g:
            raise _err(path, "grid", "is empty")
        for k, v in g.items():
            if not isinstance(v, list) or not v:
                raise _err(path, f"grid.{k}", "must be a non-empty list of values")
        keys = list(g)
        for combo in itertools.product(*(g[k] for k in keys)):
            over = dict(zip(keys, combo, strict=True))
            out.append((_setting_name(over), over))
    elif settings is not None:
        if not isinstance(settings, list) or not settings:
            raise _err(path, "settings", "must be a non-empty list of {name, set} mappings")
        for i, s in enumerate(settings):
            if not isinstance(s, dict):
                raise _err(path, f"settings.{i}", "must be a mapping with name and set")
            unknown = set(s) - {"name", "set"}
            if unknown:
                raise _err(
                    path,
                    f"settings.{i}.{sorted(unknown)[0]}",
                    "unknown key (a setting has name and set)",
                )
            over = _dotted_map(path, f"settings.{i}.set", s.get("set"))
            name = s.get("name", _setting_name(over))
            if not isinstance(name, str) or not NAME_RE.match(name):
                raise _err(
                    path,
                    f"settings.{i}.name",
                    f"{name!r} must be 1-64 characters of letters, digits, . _ -",
                )
            out.append((name, over))
    else:
        out.append(("base", {}))
    names = [n for n, _ in out]
    for n in names:
        if names.count(n) > 1:
            raise _err(path, "settings", f"setting name {n!r} repeats")
    return tuple(out)


def _merge(base: dict, over: dict) -> dict:
    from satavoid.cli import merge

    return merge(base, over)


def trial_id(sweep: str, params: Params, algorithms: tuple[str, ...], seed: int) -> str:
    dump = params.model_dump(mode="json")
    dump.pop("tracking", None)
    blob = json.dumps(
        {"sweep": sweep, "params": dump, "algorithms": list(algorithms), "seed": seed},
        sort_keys=True,
    ).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def load_sweep(
    path: str | Path, out_dir: str | Path | None = None, report_dir: str | Path | None = None
) -> SweepSpec:
    """Read and validate a sweep file and expand its trials (every trial's params are
    validated here, before anything runs)."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"sweep file not found: {path}")
    data = read_yaml(path)
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: a sweep file is a mapping (name, base_params, seeds, ...)")
    for k in data:
        if k not in KEYS:
            raise _err(path, str(k), f"unknown key (known: {', '.join(KEYS)})")
    here = path.resolve().parent

    name = data.get("name")
    if not isinstance(name, str) or not NAME_RE.match(name):
        raise _err(
            path,
            "name",
            f"{name!r}: required, 1-64 characters of letters, digits, "
            ". _ - (it names the reports folder and the MLflow runs)",
        )
    base = data.get("base_params")
    if not isinstance(base, str) or not (here / base).is_file():
        raise _err(
            path,
            "base_params",
            f"{base!r}: required, a params file (relative to the sweep file's folder)",
        )
    base_path = (here / base).resolve()
    profile = data.get("profile")
    profile_path = None
    if profile is not None:
        if not isinstance(profile, str) or not (here / profile).is_file():
            raise _err(
                path, "profile", f"{profile!r}: not a file (relative to the sweep file's folder)"
            )
        profile_path = (here / profile).resolve()
    common = _dotted_map(path, "set", data.get("set"))
    algorithms = _str_list(path, "algorithms", data.get("algorithms", ["ppo"]), ALGORITHMS)

    seeds = data.get("seeds")
    if (
        not isinstance(seeds, list)
        or not seeds
        or not all(isinstance(s, int) and not isinstance(s, bool) and 0 <= s < 2**32 for s in seeds)
    ):
        raise _err(
            path, "seeds", f"{seeds!r}: required, a non-empty list of integers in [0, 2**32)"
        )
    if len(set(seeds)) != len(seeds):
        raise _err(path, "seeds", f"a seed repeats ({seeds})")
    settings = _settings(path, data)
    controllers = _str_list(
        path,
        "controllers",
        data.get("controllers", [*algorithms, "rule_based"]),
        ALGORITHMS + CLASSICAL,
    )
    for a in algorithms:
        if a not in controllers:
            raise _err(path, "controllers", f"must include the trained algorithm {a!r}")
    eval_split = data.get("eval_split", "eval")
    if eval_split not in EVAL_SPLITS:
        raise _err(path, "eval_split", f"{eval_split!r} is not one of {', '.join(EVAL_SPLITS)}")
    episodes = data.get("episodes")
    if episodes is not None and (
        not isinstance(episodes, int) or isinstance(episodes, bool) or episodes < 1
    ):
        raise _err(path, "episodes", f"{episodes!r}: a positive integer or null (the split)")
    telemetry = data.get("telemetry", False)
    if not isinstance(telemetry, bool):
        raise _err(path, "telemetry", f"{telemetry!r}: true or false")
    metrics = _str_list(path, "metrics", data.get("metrics", list(METRICS)), METRICS)
    setting_names = [n for n, _ in settings]
    reference = data.get(
        "reference", "rule_based" if "rule_based" in controllers else setting_names[0]
    )
    if reference in CLASSICAL:
        if reference not in controllers:
            raise _err(path, "reference", f"controller {reference!r} is not in controllers")
    elif reference not in setting_names:
        raise _err(
            path,
            "reference",
            f"{reference!r} is neither an evaluated classical "
            f"controller nor a setting ({', '.join(setting_names)})",
        )
    experiment = data.get("experiment", "satavoid-sweeps")
    if not isinstance(experiment, str) or not experiment.strip():
        raise _err(path, "experiment", f"{experiment!r}: a non-empty MLflow experiment name")
    resources = data.get("resources", {}) or {}
    if not isinstance(resources, dict) or set(resources) - {"num_cpus"}:
        raise _err(path, "resources", "a mapping with num_cpus (CPUs per trial)")
    num_cpus = resources.get("num_cpus", 1)
    if isinstance(num_cpus, bool) or not isinstance(num_cpus, int | float) or num_cpus <= 0:
        raise _err(path, "resources.num_cpus", f"{num_cpus!r}: a positive number")
    retries = data.get("max_retries", 2)
    if isinstance(retries, bool) or not isinstance(retries, int) or not 0 <= retries <= 20:
        raise _err(path, "max_retries", f"{retries!r}: an integer in [0, 20]")
    reps = data.get("bootstrap_reps", 2000)
    if isinstance(reps, bool) or not isinstance(reps, int) or not 100 <= reps <= 100_000:
        raise _err(path, "bootstrap_reps", f"{reps!r}: an integer in [100, 100000]")
    for key in ("out_dir", "report_dir", "description"):
        v = data.get(key)
        if v is not None and not isinstance(v, str):
            raise _err(path, key, f"{v!r}: a string")

    base_data = read_yaml(base_path) or {}
    if not isinstance(base_data, dict):
        raise _err(path, "base_params", f"{base_path} is not a mapping of params")
    if profile_path is not None:
        base_data = _merge(base_data, read_yaml(profile_path) or {})
    root = base_path.parent
    fixed = {
        "evaluation.controllers": list(controllers),
        "evaluation.telemetry": telemetry,
        "evaluation.require_models": True,
        "risk.cdm.write": False,
        "tracking.tracking_uri": None,
    }
    if episodes is not None:
        fixed["evaluation.episodes"] = episodes
    trials = []
    for sname, over in settings:
        for s in seeds:
            d = _merge(base_data, {})
            where = f"{path}: setting {sname!r}"
            for k, v in common.items():
                set_dotted(d, k, v, f"{path}: set")
            for k, v in over.items():
                set_dotted(d, k, v, where)
            for k, v in {**fixed, "training.ppo.seed": s, "training.dqn.seed": s}.items():
                set_dotted(d, k, v, where)
            try:
                p = parse_params(d, f"{path} (setting {sname!r}, seed {s})", root=root)
            except ConfigError as exc:
                raise ConfigError(
                    f"{exc}\n  (the key is a params key set by the sweep file's "
                    "set / settings / grid, or the base params)"
                ) from None
            trials.append(
                Trial(
                    trial_id(name, p, algorithms, s),
                    sname,
                    int(s),
                    dict(over),
                    p.model_dump(mode="json"),
                    str(root),
                )
            )

    def rel(v: str | Path | None, default: str) -> Path:
        p = Path(v) if v is not None else Path(default)
        return p if p.is_absolute() else root / p

    return SweepSpec(
        path=path.resolve(),
        name=name,
        description=str(data.get("description") or ""),
        base_params=base_path,
        profile=profile_path,
        common=common,
        algorithms=algorithms,
        seeds=tuple(int(s) for s in seeds),
        settings=settings,
        controllers=controllers,
        eval_split=eval_split,
        episodes=episodes,
        telemetry=telemetry,
        reference=reference,
        metrics=metrics,
        experiment=experiment,
        out_dir=rel(
            out_dir if out_dir is not None else data.get("out_dir"), f".cache/sweeps/{name}"
        ),
        report_dir=rel(
            report_dir if report_dir is not None else data.get("report_dir"),
            f"reports/sweeps/{name}",
        ),
        num_cpus=float(num_cpus),
        max_retries=retries,
        bootstrap_reps=reps,
        root=root,
        trials=tuple(trials),
    )
