"""The burn solver's ray exits (`burns._PcExit`, one numba kernel per batch of rays): the
same numbers as doubling + bisection written on the public `pc_foster`, independent of the
numba thread count, tight on the target, clear errors for bad input."""

from __future__ import annotations

import numba
import numpy as np
import pytest

from satavoid.config import Params
from satavoid.operational import scenario as S
from satavoid.operational.burns import (
    BISECTION_STEPS,
    MAX_DOUBLINGS,
    _PcExit,
    _plane,
    min_norm_burn,
)
from satavoid.risk.covariance import CovarianceError
from satavoid.risk.pc import pc_foster

CFG = Params().operational
HBR = CFG.hbr_m


@pytest.fixture(scope="module")
def rays():
    """CDMs above 1e-4 from generated events, and 8 in-plane directions per CDM."""
    ev = S.generate(CFG, np.arange(400))
    k = 6
    rows = np.flatnonzero(ev.pc[:, k] > 1e-4)[:12]
    assert len(rows) >= 6
    r, v, c = ev.r_rel[rows, 0, k], ev.v_rel[rows, 0], ev.cov[rows, 0, k]
    e2, mu0 = _plane(r, v)
    phi = np.arange(8) * (2 * np.pi / 8) + 0.3
    u = np.stack([np.cos(phi), np.sin(phi)], -1)
    rr = np.repeat(np.arange(len(rows)), 8)
    uu = np.tile(u, (len(rows), 1))
    return e2, mu0, v, c, rr, uu


def reference_exit(e2, mu0, v, c, target, rows, u):
    """Doubling from the same first bracket, then bisection, each step one pc_foster call
    on the 3-D miss (the solver's algorithm, written on the public API)."""
    s = np.linalg.eigvalsh(e2 @ c @ np.swapaxes(e2, -1, -2))
    hi = (np.sqrt(s[:, -1]) + HBR)[rows].copy()
    lo = np.zeros_like(hi)

    def bad(length):
        mu = mu0[rows] + length[:, None] * u
        r = np.einsum("bi,bij->bj", mu, e2[rows])
        return pc_foster(r, v[rows], c[rows], HBR) > target

    for _ in range(MAX_DOUBLINGS):
        b = bad(hi)
        if not b.any():
            break
        lo, hi = np.where(b, hi, lo), np.where(b, 2 * hi, hi)
    for _ in range(BISECTION_STEPS):
        mid = 0.5 * (lo + hi)
        b = bad(mid)
        lo, hi = np.where(b, mid, lo), np.where(b, hi, mid)
    return hi


@pytest.mark.parametrize("target", [1e-5, 1e-6])
def test_ray_exit_equals_bisection_on_pc_foster(rays, target):
    e2, mu0, v, c, rr, uu = rays
    got = _PcExit(e2, mu0, v, c, HBR, target)(rr, uu)
    want = reference_exit(e2, mu0, v, c, target, rr, uu)
    np.testing.assert_array_equal(got, want)


def test_ray_exit_is_tight_on_the_target(rays):
    e2, mu0, v, c, rr, uu = rays
    target = 1e-5
    lam = _PcExit(e2, mu0, v, c, HBR, target)(rr, uu)

    def pc_at(length):
        r = np.einsum("bi,bij->bj", mu0[rr] + length[:, None] * uu, e2[rr])
        return pc_foster(r, v[rr], c[rr], HBR)

    assert (pc_at(lam) <= target).all()  # on the feasible side
    assert (pc_at(lam * (1 - 1e-7)) > target).all()  # and no further than that


def test_ray_exit_does_not_depend_on_the_thread_count(rays):
    e2, mu0, v, c, rr, uu = rays
    ex = _PcExit(e2, mu0, v, c, HBR, np.geomspace(1e-6, 1e-4, len(mu0)))
    before = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = ex(rr, uu)
        numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
        many = ex(rr, uu)
    finally:
        numba.set_num_threads(before)
    np.testing.assert_array_equal(one, many)


def test_bad_inputs_raise(rays):
    e2, mu0, v, c, rr, uu = rays
    nan_c = c.copy()
    nan_c[0, 0, 0] = np.nan
    with pytest.raises(CovarianceError, match="NaN or inf"):
        _PcExit(e2, mu0, v, nan_c, HBR, 1e-5)
    with pytest.raises(RuntimeError, match="no feasible point"):
        _PcExit(e2, mu0, v, c, HBR, -1.0)(rr, uu)  # Pc > -1 everywhere: never leaves
    asym = c.copy()
    asym[:, 0, 1] += 1e3 * np.abs(c[:, 0, 1]).max() + 1.0
    with pytest.raises(CovarianceError, match="not symmetric"), np.errstate(invalid="ignore"):
        _PcExit(e2, mu0, v, asym, HBR, 1e-5)(rr, uu)


def test_min_norm_burn_meets_the_target():
    """The end-to-end solver on the kernel: every burn brings its CDM's Pc to the target
    (from above: never more delta-v than the crossing needs, 1e-3 relative)."""
    ev = S.generate(CFG, np.arange(400))
    k = 6
    rows = np.flatnonzero(ev.pc[:, k] > 1e-4)[:12]
    r, v, c, g = ev.r_rel[rows, 0, k], ev.v_rel[rows, 0], ev.cov[rows, 0, k], ev.stm_rv[rows, k]
    b = min_norm_burn(r, v, g, cov_m2=c, hbr_m=HBR, pc_target=1e-5)
    after = pc_foster(r - np.einsum("bij,bj->bi", g, b.dv_mps), v, c, HBR)
    assert b.needed.all()
    # the plane is kept from the unmanoeuvred encounter: the 3-D check sees 1e-9 relative
    assert (after <= 1e-5 * (1 + 1e-9)).all() and (after > 0.999e-5).all()
