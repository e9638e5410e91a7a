"""``sphbench classify``: use-case weights measured from a simulation (see docs/classify.md).

Every fluid particle within reach of a boundary, in every frame, gets one of the 12 rows of the rating table
(:mod:`sphbench.classify.core`); the shares of particle-time per row are the use case's weights, written as a
weights file that ``sphbench score --weights`` reads (:mod:`sphbench.classify.result`). Inputs: sphbench run
files, or particle frames of other codes with their boundary (:mod:`sphbench.classify.inputs`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sphbench.classify.core import CONFIGS, MOTIONS, ROWS, Thresholds, classify_frame, frame_weights
from sphbench.classify.core import row_counts as _row_counts
from sphbench.classify.inputs import Sequence
from sphbench.classify.result import Classified, figure_png, read_provenance, weights_toml
from sphbench.errors import ConfigError

__all__ = [
    "CONFIGS",
    "MOTIONS",
    "ROWS",
    "Classified",
    "Thresholds",
    "classify_sequences",
    "figure_png",
    "load_inputs",
    "read_provenance",
    "weights_toml",
]


def classify_sequences(
    seqs: list[Sequence],
    th: Thresholds,
    name: str | None = None,
    window: tuple[float | None, float | None] = (None, None),
) -> Classified:
    """Row counts of every frame of every sequence (each with its own support radius where ``reach`` is
    open), of the frames with start <= time <= end where ``window`` says; a clear ConfigError where no frame
    is left or no particle comes within reach of a boundary."""
    start, end = window
    if start is not None and end is not None and not start < end:
        raise ConfigError(f"--start = {start!r} s is not before --end = {end!r} s")
    seqs = [_windowed(s, start, end) for s in seqs]
    counts, times, weights, totals, notes = [], [], [], [], []
    resolved = None
    for seq in seqs:
        t = seq.time_unit
        rth = th.resolved(seq.support_radius)
        reach = rth.resolved_reach
        resolved = resolved or rth
        if resolved.reach != rth.reach:
            notes.append(
                f"reach differs between inputs: {resolved.reach:g} m and {rth.reach:g} m (their support radii)"
            )
        if rth.sheet_spread * seq.spacing >= 2.0 * reach:
            notes.append(
                f"sheet_spread = {rth.sheet_spread:g} spacings spans the whole neighbourhood (2 x reach = "
                f"{2 * reach:g} m): no particle can be bulk"
            )
        ts = np.array([f.time for f in seq.frames])
        for f in seq.frames:
            counts.append(_row_counts(classify_frame(f.x, f.v, f.world, f.wall, seq.spacing, rth)))
            totals.append(int(np.all(np.isfinite(f.x), axis=1).sum()))
        times.append(ts)
        weights.append(frame_weights(ts))
        notes += [f"{seq.label}: {n}" for n in seq.notes]
    if resolved is None:  # load_inputs never gives no sequence
        raise ConfigError("no input to classify")
    c = Classified(
        name or (seqs[0].label if len(seqs) == 1 else "+".join(s.label for s in seqs)),
        [s.source or s.label for s in seqs],
        resolved,
        np.concatenate(times),
        t,
        np.array(counts, dtype=np.int64),
        np.concatenate(weights),
        np.array(totals),
        notes,
    )
    if c.counts.sum() == 0:
        raise ConfigError(
            f"no fluid particle comes within reach ({resolved.reach:g} m) of a boundary in any of the "
            f"{len(c.times)} frame(s) of {', '.join(c.sources)}; nothing to classify (check the "
            "boundary's units and position, or raise --reach)"
        )
    return c


def _windowed(seq: Sequence, start: float | None, end: float | None) -> Sequence:
    if start is None and end is None:
        return seq
    lo = -np.inf if start is None else start - 1e-12
    hi = np.inf if end is None else end + 1e-12
    frames = [f for f in seq.frames if lo <= f.time <= hi]
    if not frames:
        span = f"{seq.frames[0].time:g} .. {seq.frames[-1].time:g} {seq.time_unit}" if seq.frames else "none"
        raise ConfigError(f"{seq.label}: no frame between --start {start} and --end {end} (its frames: {span})")
    return Sequence(seq.label, seq.spacing, seq.support_radius, seq.time_unit, frames, seq.notes, seq.source)


def load_inputs(
    paths: list[Path],
    *,
    boundary_particles: Path | None = None,
    boundary_mesh: Path | None = None,
    particle_radius: float | None = None,
    support_radius: float | None = None,
    time_step: float | None = None,
    velocity_field: str | None = None,
    boundary_spacing: float | None = None,
) -> list[Sequence]:
    """Sphbench run files (``.nc``; each its own sequence) or the frame files of one sequence of another code."""
    from sphbench.classify import inputs

    paths = list(inputs.iter_sources(paths))
    if not paths:
        raise ConfigError("no input given: name run files (.nc) or particle frames (.vtu, .vtk, .ply)")
    runs = [p for p in paths if p.suffix == ".nc"]
    if runs:
        if len(runs) != len(paths):
            raise ConfigError("inputs mix run files (.nc) and particle frames; classify them separately")
        extra = [
            n
            for n, v in (
                ("--boundary-particles", boundary_particles),
                ("--boundary-mesh", boundary_mesh),
                ("--particle-radius", particle_radius),
                ("--time-step", time_step),
            )
            if v is not None
        ]
        if extra:
            raise ConfigError(f"{', '.join(extra)} apply to particle frames of other codes; a run file has its own")
        return [inputs.read_run_file(p) for p in runs]
    bad = [p for p in paths if p.suffix.lower() not in (".vtu", ".vtk", ".ply", ".vtp")]
    if bad:
        raise ConfigError(f"input {bad[0]} is neither a run file (.nc) nor a particle frame (.vtu, .vtk, .vtp, .ply)")
    if particle_radius is None:
        raise ConfigError(
            "particle frames need --particle-radius (the fluid particle radius r [m]; the spacing is "
            "2 r and the reach the support radius, 4 r unless --support-radius says)"
        )
    if (boundary_particles is None) == (boundary_mesh is None):
        raise ConfigError(
            "particle frames need their boundary: exactly one of --boundary-particles (samples, "
            "optionally with point data 'normal') or --boundary-mesh (a triangle mesh)"
        )
    if boundary_spacing is not None and not boundary_spacing > 0:
        raise ConfigError(f"--boundary-spacing = {boundary_spacing!r} m; allowed: > 0")
    if boundary_mesh is not None:
        wall = inputs.read_boundary_mesh(boundary_mesh, boundary_spacing or 0.8 * particle_radius)
    else:
        assert boundary_particles is not None  # exactly one of the two, checked above
        wall = inputs.read_boundary_particles(boundary_particles)
    return [inputs.read_particle_frames(paths, wall, particle_radius, support_radius, time_step, velocity_field)]


def thresholds(**kw) -> Thresholds:
    """Thresholds from options (None: the default), a ConfigError naming the field where one is invalid."""
    return Thresholds(**{k: v for k, v in kw.items() if v is not None})
