"""satavoid.risk: 2-D Pc, maximum Pc, covariance helpers, encounter frame and the 3-D Monte
Carlo Pc, against published NASA CARA / Alfano (2009) test cases (golden numbers in
tests/data/risk/, sources in its README) and analytic limits."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from satavoid.astro import dynamics
from satavoid.risk import (
    CovarianceError,
    DegenerateEncounterError,
    RiskInputError,
    check_covariance,
    combine_covariances,
    encounter_frame,
    encounter_plane,
    inertial_to_rtn,
    pc_foster,
    pc_isotropic,
    pc_max,
    pc_polar,
    pc_square,
    rtn_to_inertial,
)
from satavoid.risk import pc as pcmod
from satavoid.risk.pc3d import (
    astro_propagator,
    binomial_interval,
    kepler_propagator,
    pc_3d,
)

DATA = Path(__file__).parent / "data" / "risk"


def load(name):
    return json.loads((DATA / name).read_text())["cases"]


def rel_err(a, b):
    return abs(a - b) / abs(b)


# ----------------------------------------------------------------------------- quadrature rule
def test_gauss_kronrod_rule_is_exact_for_its_polynomial_degrees():
    x = np.concatenate([-pcmod._XGK[:7], [0.0], pcmod._XGK[6::-1]])
    wk = np.concatenate([pcmod._WGK[:7], [pcmod._WGK[7]], pcmod._WGK[6::-1]])
    xg = pcmod._XGK[1::2]  # 7-point Gauss nodes (positive half and 0)
    xg = np.concatenate([-xg[:3], [0.0], xg[2::-1]])
    wg = np.concatenate([pcmod._WG[:3], [pcmod._WG[3]], pcmod._WG[2::-1]])
    for k in range(23):
        exact = 0.0 if k % 2 else 2.0 / (k + 1)
        assert abs((wk * x**k).sum() - exact) < 1e-14, k
        if k <= 13:
            assert abs((wg * xg**k).sum() - exact) < 1e-14, k
    assert abs((wg * xg**14).sum() - 2.0 / 15) > 1e-6  # G7 is not exact beyond degree 13


# ----------------------------------------------------------------------------- CARA 2-D cases
def _eci_case(c):
    s = c["units_scale_to_m"]
    r = (np.array(c["r2"]) - np.array(c["r1"])) * s
    v = (np.array(c["v2"]) - np.array(c["v1"])) * s
    C = (np.array(c["cov1"]) + np.array(c["cov2"])) * s * s
    return r, v, C, c["hbr"] * s


CARA_ECI = {c["id"]: c for c in load("cara_pc2d_eci_cases.json")}


@pytest.mark.parametrize("cid", ["omitron_01_circle", "omitron_02"])
def test_cara_omitron_cases_reproduced_to_1e10(cid):
    # PcCircle's values (its tests hold them at RelTol 1e-10), CARA's miss convention |r_rel|
    r, v, C, h = _eci_case(CARA_ECI[cid])
    assert rel_err(pc_foster(r, v, C, h, miss="norm"), CARA_ECI[cid]["expected_pc"]) < 1e-10
    # the projected-miss default differs only by the small r.v component of these inputs
    assert rel_err(pc_foster(r, v, C, h), CARA_ECI[cid]["expected_pc"]) < 1e-3


def test_cara_pc2d_foster_circle_value_within_its_tolerance():
    c = CARA_ECI["omitron_01_foster"]  # Pc2D_Foster's own value (test RelTol 1e-3)
    r, v, C, h = _eci_case(c)
    assert rel_err(pc_foster(r, v, C, h, miss="norm"), c["expected_pc"]) < 1e-5


@pytest.mark.parametrize(
    "cid,equal_area", [("omitron_01_square", False), ("omitron_01_square_equal_area", True)]
)
def test_cara_square_hbr_cases(cid, equal_area):
    r, v, C, h = _eci_case(CARA_ECI[cid])
    got = pc_square(r, v, C, h, equal_area=equal_area, miss="norm")
    assert rel_err(got, CARA_ECI[cid]["expected_pc"]) < 1e-9


def test_cara_multi_hbr_case_spanning_zero_to_infinity():
    cases = [c for cid, c in CARA_ECI.items() if cid.startswith("multi_hbr_")]
    r, v, C, _ = _eci_case(cases[0])
    hbr = np.array([c["hbr"] for c in cases])
    exp = np.array([c["expected_pc"] for c in cases])
    got = pc_foster(np.tile(r, (len(hbr), 1)), v, C, hbr, miss="norm")  # batched, broadcast
    assert got[0] == 0.0 and got[-1] == 1.0
    # PcCircle's own values are within 3e-4 of the exact integral for HBR >= 1 km (our
    # quadrature agrees with mpmath there to 1e-14, see README); all within 1e-3
    assert np.all(np.abs(got[1:-1] / exp[1:-1] - 1) < 1e-3)
    assert np.all(np.abs(got[1:3] / exp[1:3] - 1) < 1e-7)


def test_cara_non_positive_definite_case_is_an_error_naming_the_combined_matrix():
    r, v, C, h = _eci_case(CARA_ECI["omitron_03_npd"])  # CARA remediates it and reports 0
    with pytest.raises(CovarianceError, match="combined covariance cov_rel_m2 is not positive"):
        pc_foster(r, v, C, h)
    c = CARA_ECI["omitron_03_npd"]
    with pytest.raises(CovarianceError, match="secondary covariance cov2_m2"):
        combine_covariances(c["cov1"], c["cov2"])


ALFANO = load("alfano2009_cases.json")


def _alfano_tca(c):
    t = c["tca"]
    r = np.array(t["r2_m"]) - np.array(t["r1_m"])
    v = np.array(t["v2_mps"]) - np.array(t["v1_mps"])
    C = np.array(t["cov1"])[:3, :3] + np.array(t["cov2"])[:3, :3]
    return r, v, C


def test_alfano_2009_cases_2d_pc_against_cara():
    ok = [c for c in ALFANO if c["cara_pc2d"] is not None]
    r = np.array([_alfano_tca(c)[0] for c in ok])
    v = np.array([_alfano_tca(c)[1] for c in ok])
    C = np.array([_alfano_tca(c)[2] for c in ok])
    h = np.array([c["hbr_m"] for c in ok])
    got = pc_foster(r, v, C, h, miss="norm")
    cara = np.array([c["cara_pc2d"] for c in ok])  # Pc2D_Foster, tolerance 1e-9
    unit = np.array([c["cara_pc2d_foster_unit_test"] for c in ok])  # A09's 9-digit values
    assert np.all(np.abs(got / cara - 1) < 1e-8)
    assert np.all(np.abs(got / unit - 1) < 1e-3)
    assert np.all(np.abs(pc_foster(r, v, C, h) / cara - 1) < 1e-3)  # projected miss


def test_alfano_case_12_zero_relative_velocity_is_a_clear_error():
    c = ALFANO[11]
    assert c["cara_pc2d"] is None  # CARA: NaN, 2-D undefined
    r, v, C = _alfano_tca(c)
    with pytest.raises(DegenerateEncounterError, match="use pc_3d"):
        pc_foster(r, v, C, c["hbr_m"])


def _cdm_case(c):
    r1, v1, r2, v2 = (np.array(c[k]) for k in ("r1_m", "v1_mps", "r2_m", "v2_mps"))
    if c.get("modify") == "r2=r1":
        r2 = r1.copy()
    if c.get("modify") == "v2=v1":
        v2 = v1.copy()
    C = rtn_to_inertial(np.array(c["cov1_rtn_m2"]), r1, v1) + rtn_to_inertial(
        np.array(c["cov2_rtn_m2"]), r2, v2
    )
    return r2 - r1, v2 - v1, C * c.get("cov_scale", 1.0)


@pytest.mark.parametrize("c", load("cara_pc2d_cdm_cases.json"), ids=lambda c: c["id"])
def test_cara_cdm_based_cases(c):
    r, v, C = _cdm_case(c)
    if c["expect_error"]:
        with pytest.raises(DegenerateEncounterError):
            pc_foster(r, v, C, c["hbr_m"])
        return
    got = pc_foster(r, v, C, c["hbr_m"], miss="norm")
    # zero-miss cases: CARA perturbs the miss slightly (PcCircle:ZeroMissDistance)
    tol = 1e-3 if c["modify"] or c["id"].startswith("omitron_08") else 1e-9
    assert rel_err(got, c["expected_pc"]) < tol


def test_cara_pc_method_test_conjunctions_53_real_cdms():
    cases = load("cara_pc_method_conjunctions.json")
    r, v, C = (np.array(x) for x in zip(*[_cdm_case(c) for c in cases]))
    h = np.array([c["hbr_m"] for c in cases])
    noadj = np.array([c["pc2d_noadj"] for c in cases])
    adj = np.array([c["pc2d"] for c in cases])
    got_norm = pc_foster(r, v, C, h, miss="norm")
    got_proj = pc_foster(r, v, C, h)
    assert len(cases) == 53 and (noadj > 0).all()
    assert np.max(np.abs(got_norm / noadj - 1)) < 1e-6
    # CARA's TCA adjustment moves the states to the linear closest approach: our projected miss
    assert np.max(np.abs(got_proj / adj - 1)) < 1e-6


# ----------------------------------------------------------------------------- accuracy limits
MPMATH = load("mpmath_reference_cases.json")


def _plane_inputs(c):
    a = math.radians(c["major_axis_angle_deg"])
    Q = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
    C = Q @ np.diag([c["sigma_major_m"] ** 2, c["sigma_minor_m"] ** 2, 1e6]) @ Q.T
    return np.array([c["miss_m"], 0.0, 0.0]), np.array([0.0, 0.0, 7.5e3]), C, c["hbr_m"]


@pytest.mark.parametrize("c", MPMATH, ids=lambda c: c["id"])
def test_against_40_digit_mpmath_references(c):
    got = pc_foster(*_plane_inputs(c))
    tol = {"extreme_aspect": 1e-5, "tiny_hbr": 1e-10}.get(c["id"], 1e-12)
    assert rel_err(got, c["pc"]) < tol


def test_zero_miss_isotropic_closed_form():
    s = 37.0
    R = np.array([1e-3, 0.5, 5.0, 37.0, 100.0, 250.0])
    got = pc_isotropic(0.0, s, R)
    exact = -np.expm1(-(R**2) / (2 * s * s))
    assert np.all(np.abs(got / exact - 1) < 1e-12)


def test_isotropic_offset_against_noncentral_chi_square():
    d = np.array([0.0, 10.0, 50.0, 120.0, 200.0])
    s, R = 40.0, 25.0
    exact = stats.ncx2.cdf((R / s) ** 2, 2, (d / s) ** 2)
    exact[0] = -math.expm1(-(R * R) / (2 * s * s))
    assert np.all(np.abs(pc_isotropic(d, s, R) / exact - 1) < 1e-8)


def test_underflow_returns_zero_or_tiny_positive_never_nan():
    r = np.array([[1e4, 0, 0], [700.0, 0, 0], [0.0, 0, 0]])
    v = np.array([0.0, 0.0, 1.0])
    C = np.diag([20.0**2, 20.0**2, 1.0])
    p = pc_foster(r, v, C, 5.0)
    assert p[0] == 0.0  # 500 sigma: underflows to exactly 0
    assert 0.0 < p[1] < 1e-200 and np.isfinite(p).all()
    assert rel_err(p[2], -math.expm1(-25.0 / 800.0)) < 1e-12


def test_cross_check_polar_quadrature_agrees_with_foster():
    rng = np.random.default_rng(7)
    n = 200
    r = rng.normal(size=(n, 3)) * 80.0
    v = rng.normal(size=(n, 3)) * 5e3
    A = rng.normal(size=(n, 3, 3))
    C = A @ A.transpose(0, 2, 1) * 60.0**2 + np.eye(3) * 400.0
    P = encounter_plane(r, v, C)
    h = np.minimum(rng.uniform(1.0, 40.0, n), 2.0 * P[:, 1])  # HBR up to 2 minor sigma
    a = pc_foster(r, v, C, h)
    b = pc_polar(r, v, C, h, n_radial=48, n_angular=96)
    assert (a > 1e-12).sum() > 150
    assert np.max(np.abs(a - b) / a) < 1e-9


def test_equal_area_square_error_shrinks_as_hbr_squared():
    r = np.array([120.0, 30.0, 0.0])
    v = np.array([0.0, 0.0, 1e4])
    C = np.array([[300.0**2, 1e4, 0], [1e4, 90.0**2, 0], [0, 0, 1.0]])
    errs = []
    for h in (8.0, 4.0, 2.0):
        errs.append(rel_err(pc_square(r, v, C, h), pc_foster(r, v, C, h)))
    assert errs[0] < 1e-3
    assert 3.6 < errs[0] / errs[1] < 4.4 and 3.6 < errs[1] / errs[2] < 4.4
    # the circumscribed square (side 2 HBR) bounds the disc from above
    assert pc_square(r, v, C, 8.0, equal_area=False) > pc_foster(r, v, C, 8.0)


def _random_rotation(rng):
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


def test_rotation_and_symmetry_invariance():
    rng = np.random.default_rng(3)
    r = np.array([40.0, -25.0, 10.0])
    v = np.array([1200.0, 7000.0, -300.0])
    A = rng.normal(size=(3, 3))
    C = A @ A.T * 900.0 + np.eye(3) * 100.0
    p0 = pc_foster(r, v, C, 12.0)
    for _ in range(5):
        Q = _random_rotation(rng)
        assert rel_err(pc_foster(Q @ r, Q @ v, Q @ C @ Q.T, 12.0), p0) < 1e-12
    assert rel_err(pc_foster(-r, -v, C, 12.0), p0) < 1e-12  # swap primary and secondary
    assert rel_err(pc_foster(r, 3.0 * v, C, 12.0), p0) < 1e-12  # speed does not matter
    # a component of r along v does not change the projected-miss result
    assert rel_err(pc_foster(r + 0.01 * v, v, C, 12.0), p0) < 1e-12


def test_batch_equals_loop_and_scalar_returns_float():
    rng = np.random.default_rng(5)
    r = rng.normal(size=(6, 3)) * 50
    v = rng.normal(size=(6, 3)) * 1e3
    C = np.array([np.diag(rng.uniform(100, 2500, 3)) for _ in range(6)])
    h = rng.uniform(2, 20, 6)
    batch = pc_foster(r, v, C, h)
    single = [pc_foster(r[i], v[i], C[i], h[i]) for i in range(6)]
    assert isinstance(single[0], float)
    assert np.array_equal(batch, np.array(single))
    C6 = np.zeros((6, 6, 6))
    C6[:, :3, :3] = C
    assert np.array_equal(pc_foster(r, v, C6, h), batch)  # 6x6: position block used


# ----------------------------------------------------------------------------- errors
def test_degenerate_and_bad_inputs_raise_clear_errors():
    r = np.array([10.0, 0.0, 0.0])
    v = np.array([0.0, 0.0, 1.0])
    C = np.eye(3) * 100.0
    with pytest.raises(DegenerateEncounterError, match="zero relative velocity.*pc_3d"):
        pc_foster(r, np.zeros(3), C, 5.0)
    with pytest.raises(DegenerateEncounterError):
        encounter_frame(r, np.zeros(3))
    with pytest.raises(RiskInputError, match="r_rel_m contains NaN"):
        pc_foster([np.nan, 0, 0], v, C, 5.0)
    with pytest.raises(RiskInputError, match="v_rel_mps contains NaN"):
        pc_foster(r, [0, np.inf, 1.0], C, 5.0)
    with pytest.raises(CovarianceError, match="combined covariance cov_rel_m2 contains NaN"):
        pc_foster(r, v, np.full((3, 3), np.nan), 5.0)
    with pytest.raises(RiskInputError, match="hbr_m"):
        pc_foster(r, v, C, -1.0)
    with pytest.raises(RiskInputError, match="hbr_m"):
        pc_foster(r, v, C, np.nan)
    bad = np.diag([100.0, -1.0, 100.0])
    with pytest.raises(CovarianceError, match="combined covariance cov_rel_m2 is not positive"):
        pc_foster(r, v, bad, 5.0)
    asym = C.copy()
    asym[0, 1] = 50.0
    with pytest.raises(CovarianceError, match="not symmetric"):
        pc_foster(r, v, asym, 5.0)
    # singular in the plane: no spread across y (v along z)
    with pytest.raises(CovarianceError, match="projected on the conjunction plane is singular"):
        pc_foster(r, v, np.diag([100.0, 0.0, 100.0]), 5.0)
    with pytest.raises(RiskInputError, match="batch sizes differ"):
        pc_foster(np.zeros((3, 3)) + r, np.zeros((2, 3)) + v, C, 5.0)
    with pytest.raises(RiskInputError, match="miss"):
        pc_foster(r, v, C, 5.0, miss="radial")


def test_check_covariance_names_object_and_matrix():
    good = np.eye(6)
    assert check_covariance(good, "primary", "cov1_6x6", size=6) is not None
    bad = np.eye(6)
    bad[5, 5] = -1e-3
    with pytest.raises(CovarianceError, match="secondary covariance cov2_6x6 is not positive"):
        check_covariance(bad, "secondary", "cov2_6x6")
    with pytest.raises(CovarianceError, match=r"primary covariance cov1_m2 .* batch rows \[1\]"):
        check_covariance(np.stack([np.eye(3), np.diag([1.0, np.nan, 1.0])]), "primary", "cov1_m2")
    with pytest.raises(CovarianceError, match="singular"):
        check_covariance(np.diag([1.0, 0.0, 1.0]), "combined", "C", require_definite=True)
    with pytest.raises(CovarianceError, match="shape"):
        check_covariance(np.eye(3), "primary", "cov1_6x6", size=6)


# ----------------------------------------------------------------------------- frames
def test_encounter_frame_convention():
    rng = np.random.default_rng(11)
    r = rng.normal(size=(50, 3)) * 100
    v = rng.normal(size=(50, 3)) * 1e3
    B = encounter_frame(r, v)
    eye = np.broadcast_to(np.eye(3), B.shape)
    assert np.allclose(B @ B.transpose(0, 2, 1), eye, atol=1e-14)
    assert np.allclose(np.linalg.det(B), 1.0)
    assert np.allclose(B[:, 2], v / np.linalg.norm(v, axis=1)[:, None], atol=1e-15)
    rel = np.einsum("bij,bj->bi", B, r)  # r in the frame: (|r_perp|, 0, r.z)
    assert (rel[:, 0] > 0).all() and np.allclose(rel[:, 1], 0.0, atol=1e-10)
    # zero miss: any in-plane x, still orthonormal
    B0 = encounter_frame(np.zeros(3), np.array([0.0, 0.0, 3.0]))
    assert np.allclose(B0 @ B0.T, np.eye(3)) and np.allclose(B0[2], [0, 0, 1])
    assert pc_foster(np.zeros(3), [0.0, 0.0, 3.0], np.eye(3) * 4.0, 1.0) > 0


def test_rtn_rotation_round_trip_and_known_case():
    rng = np.random.default_rng(2)
    r = np.array([7.0e6, 1.0e5, -2.0e5])
    v = np.array([-100.0, 7.4e3, 1.0e3])
    A = rng.normal(size=(6, 6))
    C6 = A @ A.T
    back = inertial_to_rtn(rtn_to_inertial(C6, r, v), r, v)
    assert np.allclose(back, C6, rtol=0, atol=1e-12 * np.abs(C6).max())
    # r along x, v along y: RTN = (x, y, z)
    C3 = np.diag([1.0, 4.0, 9.0])
    assert np.allclose(rtn_to_inertial(C3, [7e6, 0, 0], [0, 7.5e3, 0]), C3)
    # r along x, v along z: T = z, N = -y
    got = rtn_to_inertial(C3, [7e6, 0, 0], [0, 0, 7.5e3])
    assert np.allclose(got, np.diag([1.0, 9.0, 4.0]))
    # trace (total variance) is invariant, and 6x6 blocks rotate alike
    G = rtn_to_inertial(C6, r, v)
    assert math.isclose(np.trace(G[:3, :3]), np.trace(C6[:3, :3]), rel_tol=1e-12)
    assert np.allclose(G[:3, :3], rtn_to_inertial(C6[:3, :3], r, v))


# ----------------------------------------------------------------------------- maximum Pc
def test_pc_max_isotropic_closed_form():
    d, R, s = 1000.0, 5.0, 50.0
    res = pc_max([d, 0, 0], [0, 0, 7e3], np.eye(3) * s * s, R)
    sigma_at_max = s * math.sqrt(res.scale)
    assert rel_err(sigma_at_max, d / math.sqrt(2.0)) < 1e-4  # exact optimum -> d/sqrt(2)
    assert rel_err(res.pc, R * R / (math.e * d * d)) < (R / d) ** 2
    # the returned scale attains the returned Pc, which beats its neighbours
    at = pc_foster([d, 0, 0], [0, 0, 7e3], np.eye(3) * s * s * res.scale, R)
    assert rel_err(at, res.pc) < 1e-12
    for f in (0.98, 1.02):
        assert pc_foster([d, 0, 0], [0, 0, 7e3], np.eye(3) * s * s * res.scale * f, R) < res.pc


def test_pc_max_anisotropic_batch_against_dense_scan():
    r = np.array([[300.0, 40.0, 0], [50.0, 0, 0], [2.0, 0, 0]])
    v = np.array([[0.0, 0.0, 7e3]] * 3)
    C = np.array([np.diag([400.0**2, 30.0**2, 1.0])] * 3)
    h = np.array([10.0, 10.0, 5.0])
    res = pc_max(r, v, C, h)
    base = pc_foster(r, v, C, h)
    assert np.all(res.pc[:2] >= base[:2])
    ks = np.exp(np.linspace(np.log(1e-6), np.log(1e4), 4001))
    for i in range(2):
        scan = pc_foster(np.tile(r[i], (len(ks), 1)), v[i], C[i] * ks[:, None, None], h[i])
        assert res.pc[i] >= scan.max() * (1 - 1e-9)
        assert rel_err(res.pc[i], scan.max()) < 1e-5
    assert res.pc[2] == 1.0 and res.scale[2] == 0.0  # disc covers the miss point


# ----------------------------------------------------------------------------- 3-D Monte Carlo
def _a09_states(c, when):
    s = c[when]
    return (
        np.r_[s["r1_m"], s["v1_mps"]],
        np.array(s["cov1"]),
        np.r_[s["r2_m"], s["v2_mps"]],
        np.array(s["cov2"]),
    )


def test_kepler_propagation_reproduces_alfano_tca_states_from_epoch():
    prop = kepler_propagator()
    for c in ALFANO[:8]:  # GEO, LEO and MEO cases (HEO 9/10: see README)
        x1, _, x2, _ = _a09_states(c, "epoch")
        t1, _, t2, _ = _a09_states(c, "tca")
        r, v = prop(np.array([x1[:3], x2[:3]]), np.array([x1[3:], x2[3:]]), c["tca_after_epoch_s"])
        assert np.abs(r - np.array([t1[:3], t2[:3]])).max() < 1e-3  # m after 2-3.25 days
        assert np.abs(v - np.array([t1[3:], t2[3:]])).max() < 1e-6
        assert np.abs((r[1] - r[0]) - (t2[:3] - t1[:3])).max() < 1e-4


def test_kepler_agrees_with_the_project_integrator_two_body():
    x1, _, x2, _ = _a09_states(ALFANO[0], "tca")
    r0 = np.array([x1[:3], x2[:3]])
    v0 = np.array([x1[3:], x2[3:]])
    fm = dynamics.force_model(j2=False, sun=False, moon=False)
    table = np.zeros((4, 12))  # Sun/Moon off: the table is never used
    astro = astro_propagator(fm, table, 3600.0, max_step_s=10.0)
    kep = kepler_propagator()
    ra, va = astro(r0, v0, 3000.0)
    ra, va = astro(ra, va, -1000.0)  # the callable keeps time, negative steps allowed
    rk, vk = kep(r0, v0, 2000.0)
    assert np.abs(ra - rk).max() < 1e-3 and np.abs(va - vk).max() < 1e-7


@pytest.mark.parametrize("case", [1, 3, 5, 8])
def test_monte_carlo_reproduces_alfano_2009_monte_carlo(case):
    c = ALFANO[case - 1]
    x1, c1, x2, c2 = _a09_states(c, "epoch")  # Alfano's procedure: perturb the epoch states
    T, S = c["tca_after_epoch_s"], c["span_about_tca_s"]
    res = pc_3d(x1, c1, x2, c2, c["hbr_m"], T - S, T + S, n_samples=12_000, seed=case)
    assert res.trials == 12_000 and res.ci_low < res.pc < res.ci_high
    assert res.ci_low <= c["a09_mc"] <= res.ci_high  # 1e8-trial value
    assert res.ci_low <= c["cara_mc"] <= res.ci_high  # CARA's own 1e8-trial MC
    if case == 1:  # slow GEO encounter: the 2-D Pc (0.147) is far below the truth (0.217)
        assert c["cara_pc2d"] < res.ci_low


def test_monte_carlo_linear_motion_matches_2d_pc():
    # straight-line relative motion through a short window: the 2-D model is exact
    rng_states = np.array([7.0e6, 0, 0, 0, 7.5e3, 0.0])
    x2 = rng_states + np.array([30.0, 0, 0, 0, 0, 1.0e4])
    C1 = np.diag([40.0**2, 25.0**2, 25.0**2, 1e-8, 1e-8, 1e-8])
    C2 = np.diag([30.0**2, 30.0**2, 20.0**2, 1e-8, 1e-8, 1e-8])

    def straight(r, v, dt):
        return r + v * dt, v

    res = pc_3d(
        rng_states,
        C1,
        x2,
        C2,
        20.0,
        -0.05,
        0.05,
        n_samples=20_000,
        seed=4,
        propagator=straight,
        dt_s=0.01,
    )
    p2 = pc_foster(x2[:3] - rng_states[:3], x2[3:] - rng_states[3:], C1[:3, :3] + C2[:3, :3], 20.0)
    assert res.ci_low <= p2 <= res.ci_high
    again = pc_3d(
        rng_states,
        C1,
        x2,
        C2,
        20.0,
        -0.05,
        0.05,
        n_samples=20_000,
        seed=4,
        propagator=straight,
        dt_s=0.01,
    )
    assert again == res  # seeded: bit-identical
    other = pc_3d(
        rng_states,
        C1,
        x2,
        C2,
        20.0,
        -0.05,
        0.05,
        n_samples=20_000,
        seed=5,
        propagator=straight,
        dt_s=0.01,
    )
    assert other.hits != res.hits


def test_pc_3d_handles_zero_relative_velocity_and_validates_inputs():
    x = np.array([7.0e6, 0, 0, 0, 7.5e3, 0.0])
    C = np.diag([25.0, 25.0, 25.0, 1e-6, 1e-6, 1e-6])
    res = pc_3d(x, C, x, C, 10.0, -60.0, 60.0, n_samples=4000, seed=0)
    # co-located, sigma 7.07 m per axis, ~1 mm/s relative speed: about the probability of
    # starting inside the sphere (Maxwell distribution), and never below it
    p0 = stats.chi.cdf(10.0 / math.sqrt(50.0), 3)
    assert res.ci_high >= p0 and abs(res.pc - p0) < 0.03
    bad = C.copy()
    bad[0, 0] = -1.0
    with pytest.raises(CovarianceError, match="primary covariance cov1_6x6"):
        pc_3d(x, bad, x, C, 10.0, -60.0, 60.0, n_samples=10)
    with pytest.raises(CovarianceError, match="secondary covariance cov2_6x6"):
        pc_3d(x, C, x, bad, 10.0, -60.0, 60.0, n_samples=10)
    with pytest.raises(RiskInputError, match="x2 contains NaN"):
        pc_3d(x, C, x * np.nan, C, 10.0, -60.0, 60.0, n_samples=10)
    with pytest.raises(RiskInputError, match="window"):
        pc_3d(x, C, x, C, 10.0, 60.0, -60.0, n_samples=10)


def test_binomial_intervals():
    lo, hi = binomial_interval(0, 1000, method="clopper-pearson")
    assert lo == 0.0 and math.isclose(hi, 1 - 0.025 ** (1 / 1000), rel_tol=1e-9)
    lo, hi = binomial_interval(500, 1000)
    z = stats.norm.ppf(0.975)
    assert math.isclose(
        hi - lo, 2 * z / (1 + z * z / 1000) * math.sqrt(0.25 / 1000 + z * z / 4e6), rel_tol=1e-12
    )
    lo2, hi2 = binomial_interval(500, 1000, method="clopper-pearson")
    assert lo2 < lo and hi2 > hi  # exact interval is the more conservative
