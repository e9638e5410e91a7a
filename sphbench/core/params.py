"""The physical parameters every kernel reads, as one ``@wp.struct`` (parameter struct, not long
argument lists). Values are numbers, never structure: changing one needs no kernel rebuild."""

import warp as wp


@wp.struct
class SphParams:
    """Scalar simulation parameters, SI units."""

    h: float  # kernel support radius [m]
    rho0: float  # rest density of fluid and boundary [kg/m^3]
    dt: float  # time step [s]
    fluid_mass: float  # mass of one fluid particle [kg]
    w0: float  # W(0) of the cubic spline [1/m^3]: the self term of density sums
    pair_factor: float  # c_b of the boundary pressure force (Akinci et al. 2012), from the boundary method [-]
    diagonal_factor: float  # c_b in the solver's diagonal (IISPH a_ii, DFSPH alpha), from the boundary method [-]
    xsph_alpha: float  # XSPH viscosity coefficient alpha [-]
    st_gamma: float  # Akinci 2013 surface tension coefficient gamma [-]
    gravity: wp.vec3  # gravitational acceleration [m/s^2]
    n_fluid: int  # number of fluid particles
    n_boundary: int  # number of boundary particles (0: no boundary loops at all)
