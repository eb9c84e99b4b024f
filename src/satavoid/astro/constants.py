"""Physical constants, SI units; values match hapsira/astropy so validation compares alike."""

MU_EARTH_M3PS2 = 3.986004418e14  # GM of the Earth
R_EARTH_M = 6378136.6  # equatorial radius (IERS 2003)
J2_EARTH = 1.08263e-3  # second zonal harmonic
MU_SUN_M3PS2 = 1.32712442099e20
MU_MOON_M3PS2 = 4.9027998e12
G0_MPS2 = 9.80665  # standard gravity, for the rocket equation
OMEGA_EARTH_RADPS = 7.292115e-5  # sidereal rotation rate
SIDEREAL_DAY_S = 86164.0905

# Geostationary radius from Kepler's third law for one sidereal day.
R_GEO_M = (MU_EARTH_M3PS2 * (SIDEREAL_DAY_S / (2.0 * 3.141592653589793)) ** 2) ** (1.0 / 3.0)
