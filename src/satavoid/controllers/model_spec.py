"""What a saved policy needs from the env, recorded inside its model zip and checked on load.

A policy only means something with the observation it was trained on and the action head
that turns its output into thrust: the same observation size with other scales gives a
policy that acts, wrongly, without any error. Training writes `satavoid.json` into the SB3
zip (SB3 ignores files it does not know): the algorithm, the params hash of the training
run, the observation dimension and every params key that shapes the observation or the
action (`SPEC_KEYS`). `check_model(path, params, algo)` compares them with the params in use
and raises `ModelSpecError` naming each mismatching key, or the algorithm when a PPO zip
sits where a DQN is expected. Keys that do not change what the policy sees or does (reward
coefficients, the eval split, the controllers list) are free to differ.
"""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path
from typing import Any

from satavoid.env.action import PPO_HEAD_KWARGS

SPEC_FILE = "satavoid.json"
SPEC_VERSION = 2  # 2: a PPO zip's policy is DeadbandPolicy (the action head in the model)
# params keys whose value changes what the policy observes or what its output does
COMMON_KEYS = (
    "env.observation",
    "env.obs_debris",
    "env.relative_slots",
    "env.threat_horizon_s",
    "env.position_scale_m",
    "env.velocity_scale_mps",
    "physics.thrust_frame",
    "physics.max_thrust_mps2",
    "physics.control_interval_s",
)
HEAD_KEYS = {"ppo": tuple(f"training.ppo.{k}" for k in PPO_HEAD_KWARGS),
             "dqn": ("training.dqn.a0",)}

# keys recorded since a later release, with the value a spec without them was trained with
# (the setting did not exist then: its "off" value), so older models still load
ABSENT_MEANS = {"training.ppo.urgency_tca_s": None, "training.ppo.encounter_plane": False}
_MISSING = object()


class ModelSpecError(ValueError):
    """A model that does not fit the params in use; the message names what differs."""


def spec_keys(algo: str) -> tuple[str, ...]:
    return COMMON_KEYS + HEAD_KEYS[algo]


def model_spec(params, algo: str) -> dict[str, Any]:
    """The spec a model trained by `algo` with `params` carries."""
    from satavoid.env.observation import obs_dim

    flat = params.flat()
    return {
        "spec_version": SPEC_VERSION,
        "algo": algo,
        "params_hash": params.hash(),
        "obs_dim": int(obs_dim(params)),
        "keys": {k: flat[k] for k in spec_keys(algo)},
    }


def with_spec(zip_bytes: bytes, spec: dict[str, Any]) -> bytes:
    """The SB3 zip `zip_bytes` with `spec` added as satavoid.json (fixed timestamp, so the
    entry adds no wall-clock bytes)."""
    buf = io.BytesIO(zip_bytes)
    with zipfile.ZipFile(buf, "a", compression=zipfile.ZIP_DEFLATED) as zf:
        if SPEC_FILE in zf.namelist():
            raise ModelSpecError(f"the zip already holds {SPEC_FILE}")
        info = zipfile.ZipInfo(SPEC_FILE, date_time=(1980, 1, 1, 0, 0, 0))
        info.compress_type = zipfile.ZIP_DEFLATED
        zf.writestr(info, json.dumps(spec, indent=2, sort_keys=True) + "\n")
    return buf.getvalue()


def _read(path: Path) -> tuple[dict[str, Any] | None, dict[str, Any]]:
    """(satavoid spec or None, SB3's "data" record) of a model zip."""
    try:
        with zipfile.ZipFile(path) as zf:
            names = zf.namelist()
            spec = json.loads(zf.read(SPEC_FILE)) if SPEC_FILE in names else None
            data = json.loads(zf.read("data")) if "data" in names else {}
    except (zipfile.BadZipFile, OSError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ModelSpecError(f"{path} is not a readable SB3 model zip ({exc})") from None
    return spec, data


def _implied(data: dict[str, Any]) -> str | None:
    """The algorithm SB3's recorded policy class implies, or None."""
    return {"stable_baselines3.dqn.policies": "dqn",
            "stable_baselines3.common.policies": "ppo",
            "satavoid.controllers.policies": "ppo"}.get(policy_module(data))


def read_spec(path: str | Path) -> tuple[dict[str, Any] | None, str | None]:
    """(satavoid spec or None, the algorithm SB3's recorded policy class implies or None)."""
    spec, data = _read(Path(path))
    return spec, _implied(data)


def policy_module(data: dict) -> str:
    """The module of the policy class an SB3 zip's "data" records."""
    return str(data.get("policy_class", {}).get("__module__", ""))


def _ppo_head(path: Path, spec: dict, data: dict) -> None:
    """A PPO zip must hold a DeadbandPolicy whose saved head (deadband width, conjunction
    gate, throttle authority) is the recorded one."""
    if policy_module(data) != "satavoid.controllers.policies":
        raise ModelSpecError(
            f"{path}: its policy is {policy_module(data) or '<unknown>'}, not satavoid's "
            "DeadbandPolicy (the action deadband lives in the model); train it with "
            "`dvc repro train_ppo` (satavoid.training.ppo.make_model)")
    kwargs = data.get("policy_kwargs", {})
    for kw in PPO_HEAD_KWARGS:
        key = f"training.ppo.{kw}"
        have, want = kwargs.get(kw), spec["keys"].get(key, ABSENT_MEANS.get(key))
        if have != want:
            raise ModelSpecError(f"{path}: its policy's {kw} is {have!r}, its spec records "
                                 f"training.ppo.{kw} {want!r}")


def check_model(path: str | Path, params, algo: str) -> dict[str, Any]:
    """Raise ModelSpecError unless the model at `path` is an `algo` model whose recorded
    observation/action spec equals the one `params` gives; returns the recorded spec."""
    path = Path(path)
    spec, data = _read(path)
    implied = _implied(data)
    if spec is None:
        if implied is not None and implied != algo:
            raise ModelSpecError(
                f"{path} holds a {implied.upper()}-type policy, not {algo.upper()}: "
                f"models/{algo}/ must hold what `dvc repro train_{algo}` writes")
        raise ModelSpecError(
            f"{path} carries no {SPEC_FILE} (the observation and action spec it was trained "
            f"with): it was not written by this pipeline's train_{algo} stage, or by an older "
            f"version; retrain with `dvc repro train_{algo}`")
    if spec.get("algo") != algo:
        raise ModelSpecError(
            f"{path} is a {str(spec.get('algo')).upper()} model, not {algo.upper()}: "
            f"models/{algo}/ must hold what `dvc repro train_{algo}` writes")
    if int(spec.get("spec_version", 0)) < SPEC_VERSION:
        raise ModelSpecError(
            f"{path} was written by an older train_{algo} (model spec version "
            f"{spec.get('spec_version')}, this code needs {SPEC_VERSION}: "
            + ("the action deadband now lives in the model's policy" if algo == "ppo"
               else "the spec changed") + f"); retrain with `dvc repro train_{algo}`")
    want = model_spec(params, algo)
    have = {k: spec["keys"].get(k, ABSENT_MEANS.get(k, _MISSING)) for k in want["keys"]}
    diffs = [f"{k}: model trained with {'<absent>' if have[k] is _MISSING else repr(have[k])}, "
             f"params have {v!r}" for k, v in want["keys"].items() if have[k] != v]
    if spec.get("obs_dim") != want["obs_dim"]:
        diffs.append(f"observation dimension: model {spec.get('obs_dim')}, params give "
                     f"{want['obs_dim']}")
    if diffs:
        raise ModelSpecError(
            f"{path} was trained with other observation/action settings than the params in "
            f"use (model params_hash {spec.get('params_hash')}, params {want['params_hash']}):"
            "\n  " + "\n  ".join(diffs)
            + f"\nretrain (`dvc repro train_{algo}`) or evaluate with the model's settings")
    if algo == "ppo":
        _ppo_head(path, spec, data)
    return spec


def save_model(model, path: str | Path, params, algo: str) -> Path:
    """Save an SB3 model as this pipeline does: the zip plus its spec, atomically."""
    from satavoid.fileio import atomic_write_bytes

    buf = io.BytesIO()
    model.save(buf)
    return atomic_write_bytes(path, with_spec(buf.getvalue(), model_spec(params, algo)))
