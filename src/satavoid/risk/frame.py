"""The encounter (conjunction-plane) frame of a short-term encounter.

Convention: r_rel = r_secondary - r_primary, v_rel = v_secondary - v_primary (inertial, SI).
The basis is returned as rows (x, y, z) in the inertial frame of the inputs:

    z = v_rel / |v_rel|                       (normal of the conjunction plane)
    x = r_perp / |r_perp|,  r_perp = r_rel - (r_rel . z) z   (in-plane miss direction)
    y = z cross x                            (right-handed: x cross y = z)

so that the in-plane miss vector is (|r_perp|, 0) and x_enc = B r_rel. r_perp is the miss
vector at the closest approach of straight-line relative motion, so r_rel need not be taken
exactly at TCA. With zero miss (|r_perp| <= 1e-15 |r_rel|, or r_rel = 0) x is any unit vector
perpendicular to z: z cross e_k normalised, e_k the coordinate axis least aligned with z.
Zero relative velocity leaves the plane undefined (`DegenerateEncounterError`).
"""

from __future__ import annotations

import numpy as np
from numba import njit


class RiskInputError(ValueError):
    """A non-finite or mis-shaped input to a risk function (the message names it)."""


class DegenerateEncounterError(RiskInputError):
    """The 2-D short-term-encounter model is undefined (zero relative velocity)."""


ZERO_MISS_RTOL = 1e-15


@njit(cache=True)
def _frame_row(r, v, out):
    """Write the basis rows into out (3, 3); return False when |v| == 0."""
    vx, vy, vz = v[0], v[1], v[2]
    vn = np.sqrt(vx * vx + vy * vy + vz * vz)
    if not vn > 0.0:
        return False
    zx, zy, zz = vx / vn, vy / vn, vz / vn
    rz = r[0] * zx + r[1] * zy + r[2] * zz
    px, py, pz = r[0] - rz * zx, r[1] - rz * zy, r[2] - rz * zz
    pn = np.sqrt(px * px + py * py + pz * pz)
    rn = np.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2])
    if pn <= ZERO_MISS_RTOL * rn or pn == 0.0:
        # zero miss: x = z cross e_k for the axis e_k least aligned with z
        ax, ay, az = abs(zx), abs(zy), abs(zz)
        if ax <= ay and ax <= az:
            px, py, pz = 0.0, zz, -zy  # z x e_x
        elif ay <= az:
            px, py, pz = -zz, 0.0, zx  # z x e_y
        else:
            px, py, pz = zy, -zx, 0.0  # z x e_z
        pn = np.sqrt(px * px + py * py + pz * pz)
    xx, xy, xz = px / pn, py / pn, pz / pn
    out[0, 0], out[0, 1], out[0, 2] = xx, xy, xz
    out[1, 0] = zy * xz - zz * xy
    out[1, 1] = zz * xx - zx * xz
    out[1, 2] = zx * xy - zy * xx
    out[2, 0], out[2, 1], out[2, 2] = zx, zy, zz
    return True


@njit(cache=True)
def _frame_kernel(r, v, out, ok):
    for k in range(r.shape[0]):
        ok[k] = _frame_row(r[k], v[k], out[k])


def as_vectors(x, name: str) -> np.ndarray:
    """x as a float (B, 3) array (a single (3,) vector becomes B = 1); NaN/inf -> error."""
    a = np.asarray(x, dtype=float)
    if a.ndim == 1:
        a = a[None]
    if a.ndim != 2 or a.shape[1] != 3:
        raise RiskInputError(f"{name} must have shape (B, 3) or (3,), got {np.shape(x)}")
    bad = ~np.isfinite(a).all(axis=1)
    if bad.any():
        raise RiskInputError(
            f"{name} contains NaN or inf at batch rows {np.flatnonzero(bad)[:5].tolist()}"
        )
    return np.ascontiguousarray(a)


def encounter_frame(r_rel_m, v_rel_mps) -> np.ndarray:
    """Conjunction-plane basis, rows (x, y, z), shape (B, 3, 3) (or (3, 3) for single
    vectors); see the module docstring for the convention. Zero relative velocity raises
    `DegenerateEncounterError`."""
    single = np.ndim(r_rel_m) == 1 and np.ndim(v_rel_mps) == 1
    r = as_vectors(r_rel_m, "r_rel_m")
    v = as_vectors(v_rel_mps, "v_rel_mps")
    r, v = np.broadcast_arrays(r, v)
    r = np.ascontiguousarray(r)
    v = np.ascontiguousarray(v)
    out = np.empty((len(r), 3, 3))
    ok = np.empty(len(r), dtype=np.bool_)
    _frame_kernel(r, v, out, ok)
    if not ok.all():
        raise DegenerateEncounterError(
            "zero relative velocity at batch rows "
            f"{np.flatnonzero(~ok)[:5].tolist()}: the conjunction plane (and the 2-D "
            "short-term encounter model) is undefined; use pc_3d"
        )
    return out[0] if single else out
