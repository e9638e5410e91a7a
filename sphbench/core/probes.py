"""Per-step probes: reductions of per-particle quantities over each world, on the device.

A probe names a quantity (from the vocabulary below: what the core publishes per particle), a reduction
(mean, sum, max, min) and, for boundary contact, a boundary group. Experiments declare the probes they
need (``sphbench.protocol.Probe``); the core adds its own diagnostics (mean and largest speed, kinetic
energy, measured density error, particles outside the domain, mean velocity). All probes of a step are
evaluated by one kernel: with one world in strided per-thread partials (a few thousand float64 atomics
per step), with several worlds per particle into the world's slot.
"""

from __future__ import annotations

import warp as wp

#: the per-particle quantities a probe can reduce: name -> (code, units, description)
QUANTITIES: dict[str, tuple[int, str, str]] = {
    "speed": (0, "m/s", "particle speed |v|"),
    "velocity_x": (1, "m/s", "x velocity"),
    "velocity_y": (2, "m/s", "y velocity"),
    "velocity_z": (3, "m/s", "z velocity"),
    "speed_xy": (4, "m/s", "horizontal speed |v_xy|"),
    "position_x": (5, "m", "x position"),
    "position_y": (6, "m", "y position"),
    "position_z": (7, "m", "z position"),
    "kinetic_energy": (8, "J", "kinetic energy m |v|^2 / 2"),
    "density_error": (9, "1", "max(rho - rho0, 0) / rho0 by summation at the step's start"),
    "outside": (10, "1", "1 for a particle outside its world's domain box"),
    "pressure": (11, "Pa", "pressure the step applied"),
    "density": (12, "kg/m^3", "density at the step's start"),
    "boundary_contact": (13, "1", "1 for a particle with a boundary neighbour"),
    "group_contact": (14, "1", "1 for a particle with a neighbour in the given boundary group"),
    "mechanical_energy": (15, "J", "kinetic plus gravitational potential energy m (|v|^2/2 - g.x)"),
    "count": (16, "1", "1 for every particle"),
    "behind_boundary": (17, "1", "1 for a particle behind the wall plane of its nearest boundary neighbour"),
    "removed": (18, "1", "1 for a particle that left its world's domain box and was taken out of the simulation"),
    "removed_energy": (
        19,
        "J",
        "for a particle taken out of the simulation, its mechanical energy m (|v|^2/2 - "
        "g.x) when it was taken out; 0 for the others",
    ),
}
#: the quantities that read removed particles (their count and the energy they carried away); every
#: other one skips them
REMOVED_CODE = 18
REMOVED_ENERGY_CODE = 19
REDUCTIONS = {"mean": 0, "sum": 1, "max": 2, "min": 3}
REMOVED_CODE_W = wp.constant(REMOVED_CODE)
REMOVED_ENERGY_CODE_W = wp.constant(REMOVED_ENERGY_CODE)
MAX_PROBES = 32
ProbeVector = wp.types.vector(length=MAX_PROBES, dtype=wp.float64)


@wp.struct
class ProbeInputs:
    """The per-particle data the probe kernel reads."""

    x: wp.array(dtype=wp.vec3)  # world-local positions [m]
    v: wp.array(dtype=wp.vec3)  # velocities [m/s]
    rho: wp.array(dtype=float)  # densities at the step's start [kg/m^3]
    p: wp.array(dtype=float)  # pressures [Pa]
    f_world: wp.array(dtype=wp.int32)
    fb_idx: wp.array2d(dtype=wp.int32)
    fb_cnt: wp.array(dtype=wp.int32)
    x_b: wp.array(dtype=wp.vec3)
    b_group: wp.array(dtype=wp.int32)  # boundary group id per sample (0: none)
    b_normal: wp.array(dtype=wp.vec3)  # unit normal per sample, pointing into the fluid (zero: unknown)
    domain_lo: wp.array(dtype=wp.vec3)  # per world [m]
    domain_hi: wp.array(dtype=wp.vec3)
    gravity: wp.array(dtype=wp.vec3)  # gravity of each phase [m/s^2]
    phase: wp.array(dtype=wp.int32)  # current phase of each world
    removed: wp.array(dtype=wp.int32)  # per particle: step + 1 at which it was taken out (> 0), else <= 0
    exit_x: wp.array(dtype=wp.vec3)  # per removed particle: world-local position when taken out [m]
    exit_v: wp.array(dtype=wp.vec3)  # and its velocity then [m/s]
    mass: float  # fluid particle mass [kg]
    rho0: float  # rest density [kg/m^3]


@wp.struct
class ProbeCodes:
    quantity: wp.array(dtype=wp.int32)
    reduction: wp.array(dtype=wp.int32)
    param: wp.array(dtype=wp.int32)
    n: int


@wp.func
def quantity_value(code: int, param: int, i: int, inp: ProbeInputs) -> float:
    v = inp.v[i]
    out = float(0.0)
    if code == 0:
        out = wp.length(v)
    elif code == 1:
        out = v[0]
    elif code == 2:
        out = v[1]
    elif code == 3:
        out = v[2]
    elif code == 4:
        out = wp.sqrt(v[0] * v[0] + v[1] * v[1])
    elif code == 5:
        out = inp.x[i][0]
    elif code == 6:
        out = inp.x[i][1]
    elif code == 7:
        out = inp.x[i][2]
    elif code == 8:
        out = 0.5 * inp.mass * wp.dot(v, v)
    elif code == 9:
        out = wp.max(inp.rho[i] - inp.rho0, 0.0) / inp.rho0
    elif code == 10:
        w = inp.f_world[i]
        xi = inp.x[i]
        lo = inp.domain_lo[w]
        hi = inp.domain_hi[w]
        if xi[0] < lo[0] or xi[1] < lo[1] or xi[2] < lo[2] or xi[0] > hi[0] or xi[1] > hi[1] or xi[2] > hi[2]:
            out = 1.0
    elif code == 11:
        out = inp.p[i]
    elif code == 12:
        out = inp.rho[i]
    elif code == 13:
        if inp.fb_cnt[i] > 0:
            out = 1.0
    elif code == 14:
        for k in range(inp.fb_cnt[i]):
            if inp.b_group[inp.fb_idx[k, i]] == param:
                out = 1.0
    elif code == 15:
        g = inp.gravity[inp.phase[inp.f_world[i]]]
        out = inp.mass * (0.5 * wp.dot(v, v) - wp.dot(g, inp.x[i]))
    elif code == 16:
        out = 1.0
    elif code == 17:
        xi = inp.x[i]
        best = float(1.0e30)
        side = float(0.0)
        for k in range(inp.fb_cnt[i]):
            b = inp.fb_idx[k, i]
            d = xi - inp.x_b[b]
            r2 = wp.dot(d, d)
            if r2 < best:
                best = r2
                side = wp.dot(d, inp.b_normal[b])
        if side < 0.0:
            out = 1.0
    elif code == 18:
        if inp.removed[i] > 0:
            out = 1.0
    elif code == 19:
        if inp.removed[i] > 0:
            ve = inp.exit_v[i]
            g = inp.gravity[inp.phase[inp.f_world[i]]]
            out = inp.mass * (0.5 * wp.dot(ve, ve) - wp.dot(g, inp.exit_x[i]))
    return out


@wp.func
def counts(code: int, i: int, inp: ProbeInputs) -> bool:
    """Whether particle ``i`` takes part in a reduction of quantity ``code``: a removed particle only in the
    count of removed ones and the energy they carried away."""
    return inp.removed[i] <= 0 or code == REMOVED_CODE_W or code == REMOVED_ENERGY_CODE_W


@wp.func
def initial_value(reduction: int) -> wp.float64:
    out = wp.float64(0.0)
    if reduction == 2:
        out = wp.float64(-1.0e300)
    elif reduction == 3:
        out = wp.float64(1.0e300)
    return out


@wp.func
def combine(reduction: int, acc: wp.float64, value: wp.float64) -> wp.float64:
    out = acc + value
    if reduction == 2:
        out = wp.max(acc, value)
    elif reduction == 3:
        out = wp.min(acc, value)
    return out


@wp.func
def atomic_combine(out: wp.array2d(dtype=wp.float64), w: int, k: int, reduction: int, value: wp.float64):
    if reduction == 2:
        wp.atomic_max(out, w, k, value)
    elif reduction == 3:
        wp.atomic_min(out, w, k, value)
    else:
        wp.atomic_add(out, w, k, value)


@wp.kernel
def init_kernel(codes: ProbeCodes, out: wp.array2d(dtype=wp.float64)):
    w, k = wp.tid()
    if k < codes.n:
        out[w, k] = initial_value(codes.reduction[k])


@wp.kernel
def probes_one_world_kernel(
    inp: ProbeInputs, codes: ProbeCodes, n: int, stride: int, out: wp.array2d(dtype=wp.float64)
):
    t = wp.tid()
    acc = ProbeVector()
    for k in range(codes.n):
        acc[k] = initial_value(codes.reduction[k])
    i = t
    while i < n:
        for k in range(codes.n):
            if counts(codes.quantity[k], i, inp):
                value = wp.float64(quantity_value(codes.quantity[k], codes.param[k], i, inp))
                acc[k] = combine(codes.reduction[k], acc[k], value)
        i += stride
    for k in range(codes.n):
        atomic_combine(out, 0, k, codes.reduction[k], acc[k])


@wp.kernel
def probes_by_world_kernel(inp: ProbeInputs, codes: ProbeCodes, out: wp.array2d(dtype=wp.float64)):
    i = wp.tid()
    w = inp.f_world[i]
    for k in range(codes.n):
        if counts(codes.quantity[k], i, inp):
            value = wp.float64(quantity_value(codes.quantity[k], codes.param[k], i, inp))
            atomic_combine(out, w, k, codes.reduction[k], value)


@wp.kernel
def finalize_kernel(
    codes: ProbeCodes,
    counts: wp.array(dtype=wp.float64),
    raw: wp.array2d(dtype=wp.float64),
    step: wp.array(dtype=wp.int32),
    rows: wp.array(dtype=wp.int32),
    values: wp.array2d(dtype=wp.float64),
):
    """Means divide by the world's particle count (those still in the simulation); a NaN anywhere in a sum
    stays visible. Each reduction's slot is set back to its start value for the next step (so the step
    needs no initialising launch: :func:`init_kernel` runs once, before the first), and one thread advances
    the step's counters by one: the protocol's step and the log's rows (nothing reads them between the probe
    reductions and this kernel; the phase update and the log row after it read the advanced values)."""
    w, k = wp.tid()
    if w == 0 and k == 0:
        step[0] = step[0] + 1
        rows[0] = rows[0] + 1
    if k >= codes.n:
        return
    r = raw[w, k]
    raw[w, k] = initial_value(codes.reduction[k])
    if codes.reduction[k] == 0:
        r = r / wp.max(counts[w], wp.float64(1.0))
    values[w, k] = r
