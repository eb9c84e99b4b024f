"""MLflow as its users use it: the learned policies as pyfunc models, the blueprint splits as
dataset inputs, registry versions that carry their evaluation metrics.

Policy models (`log_policy_model`): a trained SB3 zip (models/<algo>/model.zip, which carries
its observation/action spec, satavoid.controllers.model_spec) is logged into the active run
as an MLflow pyfunc model named "policy" whose `predict` maps a batch of observations
(`satavoid.env.observation.observe`, (n, obs_dim) float32; a numpy array or a DataFrame of
obs_dim float columns) to the commanded throttle (n, 3) in [-1, 1]: the network's
deterministic output through the WHOLE action head (PPO: the throttle deadband; DQN: the
index into the action table), bit for bit what `SB3Policy(params, zip, algo).act(core)`
returns. The head is rebuilt on load from the spec inside the zip by the same
`satavoid.controllers.learned.action_head`, so the model needs no params file. The model
has a tensor signature (float32 (-1, obs_dim) -> float64 (-1, 3)), an input example (the
first observations of the validation split) and the tag `satavoid_sha256` (the zip's
sha256), by which `find_policy_model` finds it again. It is logged as MLflow "models from
code" (a three-line file that instantiates `SatavoidPolicyModel`; nothing is pickled), so
loading needs the satavoid package importable (`pip install` this project); the model's
requirements pin its version and those of stable-baselines3, torch, numpy, pandas, mlflow.

    import mlflow
    policy = mlflow.pyfunc.load_model("models:/satavoid-ppo/1")
    throttle = policy.predict(observe(core))          # (n, 3)

Registry (`register_evaluated`, `register_evaluated_policies`): a logged policy becomes a
version of `satavoid-ppo` / `satavoid-dqn` with its evaluation metrics (the controller's
entry of reports/metrics.json, flattened: `eval.success_rate`, `eval.terminations.collision`,
...) as model version tags. Each evaluation registers a new version: a version is a
(model, evaluation) pair; the tag `eval_run_id` names the evaluation run.

Datasets (`log_blueprint_datasets`): each blueprint split (data/blueprints/<split>.parquet)
is logged with `mlflow.log_input` as a metadata-only dataset: source the parquet file, schema
its columns, digest the first 32 hex digits of the manifest's sha256 (MLflow allows 36
characters; the whole sha256 is the input tag `sha256`), context the split name. The
manifest must be that of the params in use and the file must hash to its entry.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
import tempfile
import warnings
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import mlflow
import numpy as np
from mlflow.pyfunc import PythonModel

from satavoid.controllers.learned import ALGOS, action_head, policy_actions

POLICY_NAME = "policy"  # the logged model's name (its artifact path in the run)
REGISTERED_NAMES = {"ppo": "satavoid-ppo", "dqn": "satavoid-dqn"}
SHA_TAG = "satavoid_sha256"
RUN_URI_TAG = "policy_model_uri"  # run tag: the policy logged in that run
SKIPPED_TAG = "blueprint_datasets_skipped"  # run tag: why a split was not logged
CONFIG_FILE = "policy.json"
CONFIG_VERSION = 1
DIGEST_CHARS = 32  # MLflow's dataset digest column holds 36 characters
REQUIREMENTS = ("satavoid", "stable-baselines3", "torch", "numpy", "pandas", "mlflow")
MODEL_CODE_FILE = "satavoid_policy_model.py"
MODEL_CODE = """\
# The satavoid policy pyfunc (MLflow models from code): the class lives in the satavoid package.
import mlflow

from satavoid.mlflow_models import SatavoidPolicyModel

mlflow.models.set_model(SatavoidPolicyModel())
"""


class PolicyModelError(ValueError):
    """A policy model that cannot be logged, loaded or registered; the message says why."""


def sha256_file(path: str | Path) -> str:
    with open(path, "rb") as fh:
        return hashlib.file_digest(fh, "sha256").hexdigest()


# --------------------------------------------------------------------------- the pyfunc
def _nested(flat: Mapping[str, Any]) -> SimpleNamespace:
    """{"training.ppo.action_deadband": 0.05} -> namespace with .training.ppo.action_deadband."""
    root: dict[str, Any] = {}
    for key, value in flat.items():
        node = root
        *parents, leaf = key.split(".")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value

    def build(d: dict) -> SimpleNamespace:
        return SimpleNamespace(**{k: build(v) if isinstance(v, dict) else v
                                  for k, v in d.items()})

    return build(root)


def head_from_spec(spec: Mapping[str, Any]):
    """The action head of a model zip's spec: `action_head` on the params keys the zip
    records (model_spec.HEAD_KEYS), the same function SB3Policy calls with the params."""
    return action_head(_nested(spec["keys"]), spec["algo"])


def as_observations(model_input: Any, obs_dim: int) -> np.ndarray:
    """A batch of observations (n, obs_dim) float32 from an array or DataFrame; raises
    PolicyModelError for another shape, a non-float type or a non-finite value."""
    import pandas as pd

    arr = model_input.to_numpy() if isinstance(model_input, pd.DataFrame) else \
        np.asarray(model_input)
    if arr.ndim != 2 or arr.shape[1] != obs_dim:
        raise PolicyModelError(
            f"observations must be a (n, {obs_dim}) batch (one row per episode, obs_dim "
            f"columns), got shape {arr.shape}")
    if not np.issubdtype(arr.dtype, np.floating):
        raise PolicyModelError(f"observations must be floats (float32), got {arr.dtype}")
    arr = arr.astype(np.float32, copy=False)
    bad = ~np.isfinite(arr).all(axis=1)
    if bad.any():
        raise PolicyModelError(f"observation rows {np.flatnonzero(bad)[:10].tolist()} hold "
                               "a non-finite value")
    return arr


class SatavoidPolicyModel(PythonModel):
    """An SB3 PPO/DQN zip and its action head: observations (n, obs_dim) -> throttle (n, 3).

    Artifacts: `model_zip` (the zip with its satavoid.json spec) and `policy_config`
    (policy.json: algo, obs_dim, the zip's sha256 and spec, training.torch_threads)."""

    def load_context(self, context) -> None:
        from satavoid.controllers.model_spec import read_spec
        from satavoid.determinism import deterministic_torch

        zip_path = Path(context.artifacts["model_zip"])
        cfg_path = Path(context.artifacts["policy_config"])
        cfg = json.loads(cfg_path.read_text())
        if cfg.get("format_version") != CONFIG_VERSION:
            raise PolicyModelError(f"{cfg_path}: format_version {cfg.get('format_version')!r}"
                                   f", this satavoid reads {CONFIG_VERSION}")
        sha = sha256_file(zip_path)
        if sha != cfg["sha256"]:
            raise PolicyModelError(f"{zip_path}: sha256 {sha}, the model's {CONFIG_FILE} "
                                   f"records {cfg['sha256']}: the model files were changed")
        spec, _ = read_spec(zip_path)
        if spec != cfg["spec"]:
            raise PolicyModelError(f"{zip_path}: its satavoid.json differs from the spec in "
                                   f"{CONFIG_FILE}")
        self.algo = cfg["algo"]
        self.obs_dim = int(cfg["obs_dim"])
        deterministic_torch(int(cfg["torch_threads"]))  # as SB3Policy: byte-identical output
        if self.algo == "ppo":
            from stable_baselines3 import PPO as Algo
        else:
            from stable_baselines3 import DQN as Algo
        self.model = Algo.load(str(zip_path), device="cpu")
        self.head = head_from_spec(spec)

    def predict(self, context, model_input: np.ndarray, params=None) -> np.ndarray:  # noqa: ARG002
        obs = as_observations(model_input, self.obs_dim)
        if len(obs) == 0:
            return np.zeros((0, 3))
        return policy_actions(self.model, self.head, obs)


def policy_config(model_zip_path: str | Path, params, algo: str) -> dict[str, Any]:
    """policy.json for a zip that fits `params` (check_model raises ModelSpecError if not)."""
    from satavoid.controllers.model_spec import check_model

    spec = check_model(model_zip_path, params, algo)
    return {"format_version": CONFIG_VERSION, "algo": algo, "obs_dim": int(spec["obs_dim"]),
            "sha256": sha256_file(model_zip_path), "params_hash": spec.get("params_hash"),
            "torch_threads": int(params.training.torch_threads), "spec": spec}


def policy_signature(obs_dim: int):
    from mlflow.models import ModelSignature
    from mlflow.types import Schema, TensorSpec

    return ModelSignature(
        inputs=Schema([TensorSpec(np.dtype(np.float32), (-1, int(obs_dim)))]),
        outputs=Schema([TensorSpec(np.dtype(np.float64), (-1, 3))]))


def example_observations(params, episodes: int = 2) -> np.ndarray:
    """observe(core) on the first `episodes` blueprints of the validation split, just loaded."""
    from satavoid.env.core import BatchedCore
    from satavoid.env.observation import observe
    from satavoid.scenario.generator import ScenarioGenerator

    bps = ScenarioGenerator(params).build_split("validation", int(episodes))
    core = BatchedCore(params, len(bps), "eval")
    core.load(np.arange(len(bps)), bps)
    return observe(core)


def requirements() -> list[str]:
    out = []
    for dist in REQUIREMENTS:
        try:
            out.append(f"{dist}=={importlib.metadata.version(dist)}")
        except importlib.metadata.PackageNotFoundError:
            out.append(dist)
    return out


def _require_run(what: str):
    run = mlflow.active_run()
    if run is None:
        raise PolicyModelError(f"{what} needs an active MLflow run (satavoid.tracking."
                               "start_run, or mlflow.start_run)")
    return run


def log_policy_model(model_zip_path: str | Path, params, algo: str,
                     registered_name: str | None = None,
                     observations: np.ndarray | None = None):
    """Log the SB3 zip with its action head into the active run as the pyfunc model
    "policy"; register it as `registered_name` when given. `observations`: the input
    example (default: `example_observations(params)`). Returns MLflow's ModelInfo; its
    model_uri is also the run tag `policy_model_uri`."""
    if algo not in ALGOS:
        raise PolicyModelError(f"unknown algo {algo!r}; expected one of {ALGOS}")
    path = Path(model_zip_path)
    if not path.is_file():
        raise FileNotFoundError(f"{algo.upper()} model file {path} not found")
    _require_run("log_policy_model")
    cfg = policy_config(path, params, algo)
    example = example_observations(params) if observations is None else observations
    example = as_observations(example, cfg["obs_dim"])
    with tempfile.TemporaryDirectory(prefix="satavoid-policy-") as tmp:
        cfg_path = Path(tmp) / CONFIG_FILE
        cfg_path.write_text(json.dumps(cfg, indent=2, sort_keys=True) + "\n")
        code_path = Path(tmp) / MODEL_CODE_FILE  # MLflow's "models from code": no pickle
        code_path.write_text(MODEL_CODE)
        info = mlflow.pyfunc.log_model(
            name=POLICY_NAME,
            python_model=str(code_path),
            artifacts={"model_zip": str(path), "policy_config": str(cfg_path)},
            signature=policy_signature(cfg["obs_dim"]),
            input_example=example,
            pip_requirements=requirements(),
            registered_model_name=registered_name,
            metadata={"satavoid": {k: cfg[k] for k in ("algo", "obs_dim", "sha256",
                                                        "params_hash")}},
            tags={SHA_TAG: cfg["sha256"], "algo": algo, "params_hash": str(cfg["params_hash"])},
        )
    mlflow.set_tag(RUN_URI_TAG, info.model_uri)
    return info


# --------------------------------------------------------------------------- registry
def metric_tags(metrics: Mapping[str, Any], prefix: str = "eval") -> dict[str, str]:
    """A nested metrics dict as flat string tags: {"eval.success_rate": "0.998", ...};
    floats keep every digit (repr), lists are JSON."""
    out: dict[str, str] = {}

    def walk(key: str, value: Any) -> None:
        if isinstance(value, Mapping):
            for k, v in value.items():
                walk(f"{key}.{k}" if key else str(k), v)
        elif isinstance(value, str):
            out[key] = value
        elif isinstance(value, bool) or value is None:
            out[key] = json.dumps(value)
        elif isinstance(value, int | float | np.integer | np.floating):
            out[key] = repr(float(value)) if isinstance(value, float | np.floating) \
                else str(int(value))
        elif isinstance(value, list | tuple):
            out[key] = json.dumps([float(v) if isinstance(v, np.floating) else v
                                   for v in value])
        else:
            raise PolicyModelError(f"metric {key!r}: cannot be a tag ({type(value).__name__})")

    walk(prefix, metrics)
    return out


def _model_uri(model: str) -> str:
    """A model URI as given, or the policy a run (id) logged."""
    if ":/" in model:
        return model
    run = mlflow.MlflowClient().get_run(model)
    return run.data.tags.get(RUN_URI_TAG) or f"runs:/{model}/{POLICY_NAME}"


def register_evaluated(model: str, name: str, metrics: Mapping[str, Any]):
    """Register `model` (a model URI, or the id of the run that logged it) as a new version
    of `name`, with `metrics` (one controller's evaluation metrics) as version tags, and
    the active run's id as `eval_run_id`. Returns the ModelVersion."""
    tags = metric_tags(metrics)
    run = mlflow.active_run()
    if run is not None:
        tags["eval_run_id"] = run.info.run_id
    return mlflow.register_model(_model_uri(model), name, tags=tags)


def find_policy_model(sha256: str, experiment_ids: Sequence[str] | None = None) -> str | None:
    """The URI (models:/<id>) of the newest READY policy logged from a zip with this sha256
    in the experiments (default: the active one), or None."""
    from mlflow.entities import LoggedModelStatus

    found = mlflow.search_logged_models(
        experiment_ids=list(experiment_ids) if experiment_ids is not None else None,
        filter_string=f"tags.{SHA_TAG} = '{sha256}'",
        order_by=[{"field_name": "creation_time", "ascending": False}],
        output_format="list")
    for lm in found:
        if lm.status == LoggedModelStatus.READY and lm.name == POLICY_NAME:
            return f"models:/{lm.model_id}"
    return None


def register_evaluated_policies(params, controllers: Iterable, metrics: Mapping[str, Any]):
    """For each learned controller (SB3Policy) just evaluated: register the policy logged
    from its zip's exact bytes (found by sha256 in the active run's experiment; logged into
    the active run when training did not log it) as satavoid-<algo>, with its metrics
    (metrics[controller.name]) as tags. Call inside the evaluation run. Returns the
    ModelVersions."""
    run = _require_run("register_evaluated_policies")
    from satavoid.controllers.learned import SB3Policy

    learned = [c for c in controllers if isinstance(c, SB3Policy)]
    missing = [c.name for c in learned if c.name not in metrics]
    if missing:  # checked before anything is registered
        raise PolicyModelError(f"no metrics for controller(s) {missing} (metrics has "
                               f"{sorted(metrics)})")
    versions = []
    for ctrl in learned:
        uri = find_policy_model(sha256_file(ctrl.model_path), [run.info.experiment_id])
        if uri is None:
            uri = log_policy_model(ctrl.model_path, params, ctrl.algo).model_uri
        versions.append(register_evaluated(uri, REGISTERED_NAMES[ctrl.algo],
                                           metrics[ctrl.name]))
    return versions


# --------------------------------------------------------------------------- datasets
def _mlflow_schema(parquet_path: Path):
    import pyarrow as pa
    import pyarrow.parquet as pq
    from mlflow.types.schema import Array, ColSpec, DataType, Schema

    def dtype(t, col: str):
        if pa.types.is_string(t) or pa.types.is_large_string(t):
            return DataType.string
        if pa.types.is_boolean(t):
            return DataType.boolean
        if pa.types.is_integer(t):
            return DataType.long if t.bit_width > 32 else DataType.integer
        if pa.types.is_float64(t):
            return DataType.double
        if pa.types.is_floating(t):
            return DataType.float
        if pa.types.is_list(t) or pa.types.is_large_list(t):
            return Array(dtype(t.value_type, col))
        raise PolicyModelError(f"{parquet_path}: column {col!r} has type {t}, which has no "
                               "MLflow schema type here")

    return Schema([ColSpec(dtype(f.type, f.name), f.name)
                   for f in pq.read_schema(parquet_path)])


def _relative(path: Path, root: Path) -> str:
    try:
        return path.resolve().relative_to(root.resolve()).as_posix()
    except ValueError:
        return str(path)


def log_blueprint_datasets(params, blueprint_dir: str | Path | None = None,
                           splits: Sequence[str] | None = None, required: bool = True,
                           episodes_used: Mapping[str, int | None] | None = None) -> list:
    """Log each blueprint split (default: every split of the manifest) into the active run
    with mlflow.log_input: a metadata dataset `blueprints-<split>` (source the parquet file,
    schema its columns, digest the manifest's sha256, first 32 hex digits), context the
    split name, input tags the manifest's entry (and `episodes_used`, when the stage used
    only the first n episodes of a split: {split: n}, None for all). The blueprints must be
    those of `params` (the manifest's params hash) and the file's sha256 the manifest's;
    otherwise a FileNotFoundError / BlueprintError names the file, or, with required=False
    (a stage that regenerates the episodes rather than reading the files, e.g. training's
    validation), the split is skipped and the reason is added (one line each) to the run
    tag `blueprint_datasets_skipped`. Returns the datasets logged."""
    from mlflow.data.dataset_source_registry import resolve_dataset_source
    from mlflow.data.meta_dataset import MetaDataset

    from satavoid.scenario.blueprint import BlueprintError
    from satavoid.scenario.store import BLUEPRINT_PARAM_KEYS, REBUILD

    _require_run("log_blueprint_datasets")
    d = params.path(blueprint_dir if blueprint_dir is not None else params.scenario.out_dir)
    man = d / "manifest.json"
    out, skipped = [], []

    def fail(exc: Exception) -> None:
        if required:
            raise exc
        skipped.append(str(exc))

    try:
        if not man.is_file():
            raise FileNotFoundError(f"{man} not found; build the blueprints with "
                                    "`dvc repro build_blueprints`")
        try:
            manifest = json.loads(man.read_text())
            entries = manifest["splits"]
            built_with = manifest["params_hash"]
        except (json.JSONDecodeError, KeyError, TypeError) as exc:
            raise BlueprintError(f"{man}: not a blueprint manifest ({exc})") from None
        if built_with != params.hash(BLUEPRINT_PARAM_KEYS):
            raise BlueprintError(f"{d}: these blueprints were built with other params "
                                 f"(manifest params_hash {built_with}, the params in use "
                                 f"{params.hash(BLUEPRINT_PARAM_KEYS)}); {REBUILD}")
    except (OSError, BlueprintError) as exc:
        fail(exc)
        entries = {}
    for split in (splits if splits is not None else list(entries)):
        try:
            if split not in entries:
                if not entries:
                    continue  # the manifest itself failed: reported above
                raise BlueprintError(f"{man}: no split {split!r} (the manifest lists "
                                     f"{sorted(entries)})")
            e = entries[split]
            for key in ("file", "sha256"):
                if key not in e:
                    raise BlueprintError(f"{man}: splits.{split} has no {key!r}")
            path = d / e["file"]
            if not path.is_file():
                raise FileNotFoundError(f"{path} (split {split!r} of {man}) not found")
            sha = sha256_file(path)
            if sha != e["sha256"]:
                raise BlueprintError(f"{path}: sha256 {sha}, the manifest ({man.name}) "
                                     f"records {e['sha256']}: the file changed after it "
                                     f"was built; {REBUILD}")
        except (OSError, BlueprintError) as exc:
            fail(exc)
            continue
        with warnings.catch_warnings():  # "" and file: resolve to the same local source
            warnings.simplefilter("ignore", UserWarning)
            source = resolve_dataset_source(str(path.resolve()))
        ds = MetaDataset(source, name=f"blueprints-{split}", digest=sha[:DIGEST_CHARS],
                         schema=_mlflow_schema(path))
        tags = {"sha256": sha, "path": _relative(path, params.root)}
        tags.update({k: str(e[k]) for k in ("seed", "episodes", "collision_course") if k in e})
        tags.update({f"manifest_{k}": str(manifest[k])
                     for k in ("params_hash", "schema_version", "source") if k in manifest})
        n_used = (episodes_used or {}).get(split)
        if n_used is not None:
            tags["episodes_used"] = str(min(int(n_used), int(e.get("episodes", n_used))))
        mlflow.log_input(ds, context=split, tags=tags)
        out.append(ds)
    if skipped:
        run = mlflow.active_run()
        before = mlflow.MlflowClient().get_run(run.info.run_id).data.tags.get(SKIPPED_TAG)
        mlflow.set_tag(SKIPPED_TAG, "\n".join([before, *skipped] if before else skipped)[:5000])
    return out
