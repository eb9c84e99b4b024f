"""Conjunction risk: encounter frame, 2-D Pc (Foster, with independent cross-checks),
3-D Monte Carlo Pc for slow / long encounters, maximum Pc, covariance helpers, CDM I/O,
and the simulator's state-transition matrix with covariance propagation (stm).

Self-contained: imports only satavoid.astro, numpy, scipy and numba. See docs/risk.md.
"""

from satavoid.risk.covariance import (
    CovarianceError,
    check_covariance,
    combine_covariances,
    inertial_to_rtn,
    rtn_to_inertial,
)
from satavoid.risk.frame import DegenerateEncounterError, RiskInputError, encounter_frame
from satavoid.risk.pc import (
    PcMax,
    encounter_plane,
    pc_foster,
    pc_isotropic,
    pc_max,
    pc_polar,
    pc_square,
)
from satavoid.risk.pc3d import (
    MonteCarloPc,
    astro_propagator,
    binomial_interval,
    kepler_propagator,
    pc_3d,
)
from satavoid.risk.stm import (
    StmTrajectory,
    acceleration_gradient,
    covariance_from_rtn,
    covariance_to_rtn,
    propagate_covariance,
    propagate_with_stm,
    rtn_covariance,
    white_noise_acceleration_q,
)

__all__ = [
    "StmTrajectory",
    "acceleration_gradient",
    "covariance_from_rtn",
    "covariance_to_rtn",
    "propagate_covariance",
    "propagate_with_stm",
    "rtn_covariance",
    "white_noise_acceleration_q",
    "CovarianceError",
    "MonteCarloPc",
    "astro_propagator",
    "binomial_interval",
    "kepler_propagator",
    "pc_3d",
    "DegenerateEncounterError",
    "PcMax",
    "RiskInputError",
    "check_covariance",
    "combine_covariances",
    "encounter_frame",
    "encounter_plane",
    "inertial_to_rtn",
    "pc_foster",
    "pc_isotropic",
    "pc_max",
    "pc_polar",
    "pc_square",
    "rtn_to_inertial",
]
