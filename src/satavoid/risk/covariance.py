"""Covariance helpers: checks, RTN <-> inertial rotation, combining two objects.

Conventions (SI): position block in m^2, position-velocity block in m^2/s, velocity block in
m^2/s^2. The RTN frame of an object is the one of `satavoid.astro.dynamics.rtn_basis`: rows
R = r/|r|, N = (r x v)/|r x v|, T = N x R, expressed in the inertial frame of (r, v).

The 6x6 rotation is the block-diagonal diag(B, B) of the 3x3 one (B: rows R, T, N), i.e. the
RTN axes are treated as fixed at the epoch of the covariance; the omega x r coupling of a
rotating frame is not applied. This is the convention of CCSDS CDM covariances as used in
conjunction assessment practice (NASA CARA's RIC2ECI does the same).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from satavoid.astro.dynamics import rtn_basis

# Eigenvalues above -PSD_RTOL * (largest |eigenvalue|) count as zero (rounding in the inputs:
# covariances printed with 14-16 digits are often PSD only to ~1e-14 relative).
PSD_RTOL = 1e-10
SYMMETRY_RTOL = 1e-8


class CovarianceError(ValueError):
    """A covariance that is not a finite, symmetric, positive semi-definite matrix (or is
    singular where a definite one is required). The message names the object ("primary",
    "secondary", "combined") and the matrix (argument name), and the failing batch rows."""


def _rows(mask: np.ndarray, limit: int = 5) -> list[int]:
    return np.flatnonzero(np.asarray(mask).reshape(-1))[:limit].tolist()


@njit(cache=True)
def _psd3(a, b, c, d, e, f, tau):
    """True when the symmetric [[a, d, e], [d, b, f], [e, f, c]] + tau I is positive definite,
    i.e. its smallest eigenvalue exceeds -tau (Cholesky: backward stable, unlike closed-form
    eigenvalues, which lose sqrt(eps) relative accuracy for clustered eigenvalues)."""
    l11 = a + tau
    if not l11 > 0.0:
        return False
    l11 = np.sqrt(l11)
    l21 = d / l11
    l31 = e / l11
    p2 = b + tau - l21 * l21
    if not p2 > 0.0:
        return False
    l22 = np.sqrt(p2)
    l32 = (f - l31 * l21) / l22
    p3 = c + tau - l31 * l31 - l32 * l32
    return p3 > 0.0


def covariance_problems(cov: np.ndarray, require_definite: bool = False) -> dict[str, np.ndarray]:
    """Per-row problem masks of a batch of square covariances (..., n, n): 'nonfinite',
    'asymmetric', 'not_psd' (an eigenvalue below -PSD_RTOL * max |eigenvalue|) and, with
    require_definite, 'singular' (no eigenvalue above PSD_RTOL * max)."""
    c = np.asarray(cov, dtype=float)
    flat = c.reshape((-1,) + c.shape[-2:])
    bad_nf = ~np.isfinite(flat).all(axis=(-2, -1))
    safe = np.where(bad_nf[:, None, None], 0.0, flat)
    scale = np.maximum(np.abs(safe).max(axis=(-2, -1)), 1e-300)
    asym = np.abs(safe - np.swapaxes(safe, -1, -2)).max(axis=(-2, -1)) > SYMMETRY_RTOL * scale
    sym = 0.5 * (safe + np.swapaxes(safe, -1, -2))
    w = np.linalg.eigvalsh(sym)
    top = np.maximum(np.abs(w).max(axis=-1), 1e-300)
    not_psd = w[:, 0] < -PSD_RTOL * top
    out = {"nonfinite": bad_nf, "asymmetric": asym & ~bad_nf, "not_psd": not_psd & ~bad_nf}
    if require_definite:
        out["singular"] = (w[:, 0] <= PSD_RTOL * top) & ~not_psd & ~bad_nf
    return out


def check_covariance(
    cov, obj: str, name: str, size: int | None = None, require_definite: bool = False
) -> np.ndarray:
    """Validate a covariance batch (..., n, n) and return it as a float array.

    Raises `CovarianceError` naming `obj` ("primary", "secondary" or "combined") and `name`
    (the argument, e.g. "cov1_m2") with the first offending batch rows when an entry is NaN or
    inf, the matrix is not symmetric, not positive semi-definite, or (require_definite)
    singular."""
    c = np.asarray(cov, dtype=float)
    n = c.shape[-1] if c.ndim >= 2 else None
    if c.ndim < 2 or c.shape[-2] != n or (size is not None and n != size):
        want = f"(..., {size}, {size})" if size else "(..., n, n)"
        raise CovarianceError(f"{obj} covariance {name}: shape {c.shape}, expected {want}")
    probs = covariance_problems(c, require_definite)
    what = {
        "nonfinite": "contains NaN or inf",
        "asymmetric": f"is not symmetric (relative asymmetry > {SYMMETRY_RTOL:g})",
        "not_psd": "is not positive semi-definite (negative eigenvalue)",
        "singular": "is singular (a positive definite matrix is required)",
    }
    for key, mask in probs.items():
        if mask.any():
            rows = _rows(mask)
            where = "" if c.ndim == 2 else f" at batch rows {rows}"
            raise CovarianceError(f"{obj} covariance {name} {what[key]}{where}")
    return c


def rtn_frame(r_m, v_mps) -> np.ndarray:
    """The RTN basis (..., 3, 3) (rows R, T, N; `dynamics.rtn_basis`) of states (..., 3),
    checked: finite, r != 0, r not parallel to v (ValueError otherwise)."""
    r = np.asarray(r_m, dtype=float)
    v = np.asarray(v_mps, dtype=float)
    for arr, nm in ((r, "r_m"), (v, "v_mps")):
        if arr.shape[-1:] != (3,):
            raise ValueError(f"{nm} must have shape (..., 3), got {arr.shape}")
        if not np.isfinite(arr).all():
            raise ValueError(f"{nm} contains NaN or inf")
    h = np.cross(r, v)
    if (np.linalg.norm(r, axis=-1) == 0).any() or (np.linalg.norm(h, axis=-1) == 0).any():
        raise ValueError("RTN frame undefined: r = 0 or r parallel to v")
    return rtn_basis(r, v)


def _rotate(cov, B, inverse: bool) -> np.ndarray:
    c = np.asarray(cov, dtype=float)
    n = c.shape[-1]
    if c.shape[-2:] not in ((3, 3), (6, 6)):
        raise ValueError(f"covariance must be (..., 3, 3) or (..., 6, 6), got {c.shape}")
    if n == 6:
        M = np.zeros(B.shape[:-2] + (6, 6))
        M[..., :3, :3] = B
        M[..., 3:, 3:] = B
    else:
        M = B
    # rows of B: RTN unit vectors in inertial coordinates; x_rtn = B x_inertial
    if inverse:  # inertial -> RTN
        return M @ c @ np.swapaxes(M, -1, -2)
    return np.swapaxes(M, -1, -2) @ c @ M


def rtn_to_inertial(cov_rtn, r_m, v_mps) -> np.ndarray:
    """Rotate a 3x3 or 6x6 RTN covariance (..., n, n) of the object at (r_m, v_mps) (..., 3)
    to the inertial frame of r, v: C_in = M^T C_rtn M, M = B or diag(B, B)."""
    return _rotate(cov_rtn, rtn_frame(r_m, v_mps), inverse=False)


def inertial_to_rtn(cov_inertial, r_m, v_mps) -> np.ndarray:
    """Inverse of `rtn_to_inertial`: C_rtn = M C_in M^T."""
    return _rotate(cov_inertial, rtn_frame(r_m, v_mps), inverse=True)


def combine_covariances(cov1_m2, cov2_m2, check: bool = True) -> np.ndarray:
    """Combined relative covariance of two uncorrelated objects (same frame, same shape):
    C = C1 + C2. With `check`, each input is validated first (CovarianceError naming
    "primary"/"secondary")."""
    c1 = np.asarray(cov1_m2, dtype=float)
    c2 = np.asarray(cov2_m2, dtype=float)
    if check:
        check_covariance(c1, "primary", "cov1_m2")
        check_covariance(c2, "secondary", "cov2_m2")
    if c1.shape[-2:] != c2.shape[-2:]:
        raise CovarianceError(
            f"primary {c1.shape} and secondary {c2.shape} covariances differ in size"
        )
    return c1 + c2
