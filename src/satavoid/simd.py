"""One SIMD level for every x86-64 CPU: the same bits on an AVX2 and on an AVX-512 machine.

numpy (its float64 sin, cos, exp, log loops have AVX-512 variants), OpenBLAS (numpy's and
scipy's), MKL (torch's BLAS), oneDNN and torch's own ATen kernels choose their code paths
for the CPU they find at run time, and different paths round differently in the last bit.
The physics and PPO's updates carry a last bit into a different trajectory and, over a
million steps, a different policy. The paper-scale `dvc repro` of one commit, lock file and
package set gave other blueprints (one byte apart in size), other PPO and DQN models and
other tables (PPO 0.887 against 0.923 m/s of mean delta-v) on two machines of this kind,
with nothing to say why; with the code and packages the same, this run-time dispatch is the
likeliest cause (forcing a lower level on one machine changes the bits of numpy's and
torch's results, tests/test_simd.py).

`pin()` sets each library's switch to the AVX2 level, the level every CI and workstation
x86-64 CPU of the last decade has, unless the variable is already set (yours wins):

    NPY_DISABLE_CPU_FEATURES  the AVX-512 families numpy 1.26 dispatches to
    OPENBLAS_CORETYPE         Haswell (the AVX2 kernels, also what OpenBLAS runs on Zen)
    MKL_CBWR                  AVX2 (MKL's conditional numerical reproducibility)
    ONEDNN_MAX_CPU_ISA        AVX2
    ATEN_CPU_CAPABILITY       avx2

Each is read once, when its library loads, so `pin()` runs first thing on `import satavoid`
(the CLI and every DVC stage script import satavoid before numpy); processes
started from it (DVC stages, Ray workers, the seed study's pool) inherit the variables.
On an AVX2 machine the numpy, OpenBLAS, oneDNN and ATen pins change no bit (tested); MKL's
own choice on an AMD CPU is not its AVX2 path, so there MKL_CBWR moves the last bits of a PPO
update (tested): models trained before the pins existed are not re-made bit for bit.
It is skipped, and `status()` says why, off x86-64, on a CPU without AVX2 and FMA, with
SATAVOID_SIMD=native (the libraries' own choice: faster on AVX-512, other bits), and it
reports `late` when numpy was imported before satavoid (this process keeps numpy's choice;
its children get the pins). numba compiles for the host CPU, with no fast-math and so no
reassociation: its results do not depend on the vector width.
"""

from __future__ import annotations

import os
import platform
import sys

# numpy 1.26's AVX-512 dispatch targets (an unknown name only draws an ImportWarning)
_NPY_AVX512 = "AVX512F AVX512CD AVX512_KNL AVX512_KNM AVX512_SKX AVX512_CLX AVX512_CNL AVX512_ICL"

PINS = {
    "NPY_DISABLE_CPU_FEATURES": _NPY_AVX512,
    "OPENBLAS_CORETYPE": "Haswell",
    "MKL_CBWR": "AVX2",
    "ONEDNN_MAX_CPU_ISA": "AVX2",
    "ATEN_CPU_CAPABILITY": "avx2",
}
OPT_OUT = "SATAVOID_SIMD"  # "native": leave every library its own choice

_status: dict = {"pinned": False, "reason": "pin() not called", "set": {}}


def _cpu_flags() -> set[str]:
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="replace") as fh:
            for line in fh:
                if line.startswith("flags"):
                    return set(line.split(":", 1)[1].split())
    except OSError:
        pass
    return set()


def pin(environ=None, flags: set[str] | None = None, machine: str | None = None,
        numpy_loaded: bool | None = None) -> dict:
    """Set the AVX2-level pins in `environ` (default os.environ) where unset; returns
    `status()`. The keyword arguments exist for the tests."""
    env = os.environ if environ is None else environ
    machine = platform.machine() if machine is None else machine
    if env.get(OPT_OUT, "").strip().lower() == "native":
        return _set_status(False, f"{OPT_OUT}=native: every library picks its own code path", {})
    if machine.lower() not in ("x86_64", "amd64"):
        return _set_status(False, f"not x86-64 ({machine}): no pins for this CPU family", {})
    flags = _cpu_flags() if flags is None else flags
    if not {"avx2", "fma"} <= flags:
        return _set_status(False, "the CPU lacks AVX2 or FMA: the libraries' own code paths",
                           {})
    applied = {}
    for key, value in PINS.items():
        if key not in env:
            env[key] = value
            applied[key] = value
    loaded = ("numpy" in sys.modules) if numpy_loaded is None else numpy_loaded
    reason = ("late: numpy was imported before satavoid, so this process keeps numpy's own "
              "choice (the pins reach its child processes)" if loaded else "AVX2 level")
    return _set_status(True, reason, applied)


def _set_status(pinned: bool, reason: str, applied: dict) -> dict:
    _status.update(pinned=pinned, reason=reason, set=dict(applied))
    return status()


def status() -> dict:
    """{"pinned": bool, "reason": str, "set": the variables pin() set}, plus the values in
    force now of every pinned variable (None: unset)."""
    return {**_status, "set": dict(_status["set"]),
            "in_force": {k: os.environ.get(k) for k in PINS}}


def summary() -> str:
    """One line for logs and MLflow tags."""
    s = status()
    if not s["pinned"]:
        return f"unpinned ({s['reason']})"
    return "avx2" if s["reason"] == "AVX2 level" else f"avx2 ({s['reason']})"
