"""satavoid.simd: one SIMD level on every x86-64 CPU (the module docstring).

The fingerprint test is the cross-machine check: the bits of a small piece of everything a
run computes (scenario blueprints through the numba propagator and numpy's trigonometry,
the batched core's steps with thrust, a torch MLP's gradients and matrix products, a few
SB3 PPO updates) must be
the reference machine's on any x86-64 CPU with AVX2 and FMA. It fails, naming the pins in
force, on a CPU whose libraries still round differently under the pins.
"""

from __future__ import annotations

import ast
import json
import os
import platform
import subprocess
import sys
from pathlib import Path

import pytest

from satavoid import simd

# recorded on the reference machine (2-core AMD EPYC with AVX2, no AVX-512; the lock file's
# numpy 1.26.4, numba 0.68.1, torch 2.13.0+cpu, stable-baselines3) with the pins in force
REFERENCE = {
    "blueprints": "0cbef5264b2ff086",
    "core": "eed6ba1fc9b32151",
    "torch": "6cb41f689e2dcc45",
    "numpy": "deb97f1419797baa",
    "sb3": "c80e54ccfbc0e6d6",
}

FINGERPRINT = r"""
import hashlib, json, sys
import satavoid  # first: the pins
import numpy as np
import torch
from satavoid.config import Params
from satavoid.env.core import BatchedCore
from satavoid.scenario.generator import ScenarioGenerator

def h(*arrays):
    m = hashlib.sha256()
    for a in arrays:
        m.update(np.ascontiguousarray(np.asarray(a, dtype=np.float64)).tobytes())
    return m.hexdigest()[:16]

p = Params()
bps = ScenarioGenerator(p).build_split("eval", episodes=4)
out = {"blueprints": h(*[x for bp in bps for x in (bp.agent_r_m, bp.agent_v_mps,
                                                  bp.debris_r_m, bp.debris_v_mps)])}
core = BatchedCore(p, len(bps), "eval", capacity=max(bp.n_debris for bp in bps))
core.load(np.arange(len(bps)), bps)
rng = np.random.default_rng(5)
rewards = []
for _ in range(30):
    rewards.append(core.step(rng.uniform(-1.0, 1.0, (len(bps), 3))).reward)
out["core"] = h(core.agent_r, core.agent_v, core.debris_r, *rewards)
torch.manual_seed(0)
torch.set_num_threads(1)
net = torch.nn.Sequential(torch.nn.Linear(64, 256), torch.nn.Tanh(), torch.nn.Linear(256, 128),
                          torch.nn.Tanh(), torch.nn.Linear(128, 3))
x = torch.randn(512, 64)
loss = (net(x) ** 2).mean() + torch.exp(-x).sum() * 1e-6
loss.backward()
a, b = torch.randn(300, 257), torch.randn(257, 129)
out["torch"] = h(*[q.grad.double().numpy() for q in net.parameters()], (a @ b).double().numpy(),
                 torch.tanh(a).double().numpy())
z = np.random.default_rng(0).normal(size=100_000)
m = z[:40_000].reshape(200, 200)
out["numpy"] = h(np.sin(z), np.cos(z), np.exp(z), np.log(np.abs(z) + 1e-3), np.arctan2(z, 1.0 - z),
                 m @ m, np.linalg.solve(m + 200.0 * np.eye(200), z[:200]))
import gymnasium as gym
from stable_baselines3 import PPO
ppo = PPO("MlpPolicy", gym.make("Pendulum-v1"), n_steps=256, batch_size=64, n_epochs=2, seed=3,
          device="cpu", policy_kwargs={"net_arch": [64, 64]})
ppo.learn(512)  # a Gaussian policy's whole update path (MKL's kernels among them)
out["sb3"] = h(*[q.detach().double().numpy() for q in ppo.policy.parameters()])
out["status"] = satavoid.simd.status()
print(json.dumps(out))
"""


def _clean_env(**extra) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in simd.PINS and k != simd.OPT_OUT}
    env.update(extra)
    return env


def _run(code: str, **extra) -> dict:
    out = subprocess.run([sys.executable, "-c", code], env=_clean_env(**extra), check=True,
                         capture_output=True, text=True, timeout=300)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _x86_avx2() -> bool:
    return (platform.machine().lower() in ("x86_64", "amd64")
            and {"avx2", "fma"} <= simd._cpu_flags())


needs_avx2 = pytest.mark.skipif(not _x86_avx2(), reason="the pins are for x86-64 with AVX2")


def test_pin_sets_only_unset_variables_and_honours_opt_out():
    env = {"MKL_CBWR": "COMPATIBLE"}
    st = simd.pin(env, flags={"avx2", "fma"}, machine="x86_64", numpy_loaded=False)
    assert st["pinned"] and st["reason"] == "AVX2 level"
    assert env["MKL_CBWR"] == "COMPATIBLE"  # the user's value wins
    assert set(st["set"]) == set(simd.PINS) - {"MKL_CBWR"}
    assert all(env[k] == v for k, v in st["set"].items())
    env = {simd.OPT_OUT: "native"}
    assert not simd.pin(env, flags={"avx2", "fma"}, machine="x86_64")["pinned"]
    assert set(env) == {simd.OPT_OUT}
    env = {}
    st = simd.pin(env, flags={"avx", "sse4_2"}, machine="x86_64")
    assert not st["pinned"] and "AVX2" in st["reason"] and env == {}
    st = simd.pin(env, flags=set(), machine="aarch64")
    assert not st["pinned"] and "x86-64" in st["reason"] and env == {}
    st = simd.pin({}, flags={"avx2", "fma"}, machine="x86_64", numpy_loaded=True)
    assert st["pinned"] and st["reason"].startswith("late")
    simd.pin()  # this process's status back to what `import satavoid` found


@needs_avx2
def test_import_satavoid_pins_torch_and_numpy_before_they_load():
    code = ("import json, satavoid, numpy, torch; from numpy.core._multiarray_umath import "
            "__cpu_features__ as f; print(json.dumps({'torch': torch.backends.cpu."
            "get_cpu_capability(), 'avx512f': f['AVX512F'], 'avx2': f['AVX2'], "
            "'status': satavoid.simd.status(), 'summary': satavoid.simd.summary()}))")
    r = _run(code)
    assert r["torch"] == "AVX2" and not r["avx512f"] and r["avx2"]
    assert r["status"]["pinned"] and r["summary"] == "avx2"
    assert r["status"]["in_force"] == simd.PINS
    # a variable set by the user is kept: torch at its baseline level
    r = _run(code, ATEN_CPU_CAPABILITY="default")
    assert r["torch"] == "DEFAULT" and r["status"]["in_force"]["ATEN_CPU_CAPABILITY"] == "default"
    r = _run(code, SATAVOID_SIMD="native")
    assert not r["status"]["pinned"] and r["summary"].startswith("unpinned")


@needs_avx2
def test_the_dispatch_level_changes_bits_so_the_pin_matters():
    """Forcing a lower level changes torch's and numpy's bits on this machine: results do
    depend on the dispatch, which is why it is pinned (not a no-op test)."""
    pinned = _run(FINGERPRINT)
    low = _run(FINGERPRINT, ATEN_CPU_CAPABILITY="default", MKL_CBWR="COMPATIBLE",
               ONEDNN_MAX_CPU_ISA="SSE41", OPENBLAS_CORETYPE="Prescott",
               NPY_DISABLE_CPU_FEATURES="AVX AVX2 FMA3 F16C " + simd._NPY_AVX512)
    assert low["torch"] != pinned["torch"]
    assert low["numpy"] != pinned["numpy"]
    # MKL's own choice on an AMD CPU is not its AVX2 path: the pin moves a PPO update
    native_mkl = _run(FINGERPRINT, SATAVOID_SIMD="native")
    if "GenuineIntel" not in open("/proc/cpuinfo").read():
        assert native_mkl["sb3"] != pinned["sb3"]


@needs_avx2
def test_fingerprint_matches_the_reference_machine():
    r = _run(FINGERPRINT)
    got = {k: r[k] for k in REFERENCE}
    assert got == REFERENCE, (
        f"this CPU computes other bits than the reference machine under the SIMD pins "
        f"({r['status']}): runs here will not reproduce the committed dvc.lock outputs; "
        f"fingerprint {got}")


PROBES = sorted((Path(__file__).resolve().parents[1] / "docs" / "probes").glob("*.py"))


@needs_avx2
@pytest.mark.parametrize("probe", PROBES, ids=lambda p: p.name)
def test_every_probe_loads_satavoid_before_numpy(probe):
    """A probe run outside the CLI is pinned too: loading the probe's file in a fresh
    interpreter leaves satavoid.simd's pins in force for numpy (not `late`). A probe that
    imported numpy, torch or SB3 first kept numpy's own dispatch (AVX-512 here) while torch
    was pinned. An optional package the probe needs (sb3-contrib) may be missing: the pins
    are settled by then."""
    code = ("import importlib.util, json\n"
            f"spec = importlib.util.spec_from_file_location('probe', {str(probe)!r})\n"
            "m = importlib.util.module_from_spec(spec)\n"
            "try:\n    spec.loader.exec_module(m)\nexcept ModuleNotFoundError:\n    pass\n"
            "import satavoid\n"
            "from numpy.core._multiarray_umath import __cpu_features__ as f\n"
            "print(json.dumps({'status': satavoid.simd.status(), 'avx512f': f['AVX512F']}))")
    r = _run(code)
    assert r["status"]["pinned"] and not r["status"]["reason"].startswith("late"), r["status"]
    assert not r["avx512f"]
    # and by its text, for a probe whose package is missing here (the load stopped early)
    first = next(n for n in ast.parse(probe.read_text()).body
                 if isinstance(n, ast.Import | ast.ImportFrom)
                 and not (isinstance(n, ast.ImportFrom) and n.module == "__future__"))
    assert isinstance(first, ast.Import) and first.names[0].name == "satavoid", probe.name
