"""What a run records besides its step log: frames of per-particle fields (every snapshot interval, and the
final state), snapshots of whole fields at listed times after a phase's start, appended to the run files."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from sphbench.protocol import Protocol
from sphbench.run.recorder import FRAME_FIELDS
from sphbench.run.state import RunFile, WorldState

if TYPE_CHECKING:
    pass


def recording(protocol: Protocol, phase: np.ndarray, worlds, status: list[WorldState] | None = None) -> bool:
    n = len(protocol.phases)
    return any(
        phase[w] < n and protocol.phases[int(phase[w])].record and (status is None or status[w].status == "ok")
        for w in worlds
    )


def records_frames(protocol: Protocol) -> bool:
    """Whether the protocol takes frames at all (a recorded phase, and fields or statistics to record)."""
    return any(ph.record for ph in protocol.phases) and bool(protocol.frame_fields or protocol.frame_stats)


def needs_final_frame(f: RunFile, step: int, dt: float) -> bool:
    """Whether a file's last frame is older than its end (the step its last world finished, or now)."""
    end = (f.done_step if f.done_step is not None else step) * dt
    return not f.writer.n_frames or f.writer.last_frame_time < end - 0.5 * dt


def append_rows(f: RunFile, rows: np.ndarray, first_step: int, state, dt: float, n_phases: int) -> None:
    """Append the chunk's rows up to the step at which the file's last world finished."""
    if f.done_step is not None:
        return
    ended = state.ended_at[f.worlds.start : f.worlds.stop, n_phases - 1]
    phase = state.phase[f.worlds.start : f.worlds.stop]
    failed = state.failed[f.worlds.start : f.worlds.stop]
    upto = rows.shape[0]
    finished = (phase >= n_phases) | (failed > 0)
    if np.all(finished):
        last = max([int(e) for e in ended if e >= 0] + [int(s) for s in failed if s > 0] + [first_step - 1])
        upto = max(0, min(upto, last - first_step + 1))
        f.done_step = last
    f.writer.append_steps(rows[:upto, f.worlds.start : f.worlds.stop, :], first_step, dt)


def take_frame(
    sim, protocol: Protocol, files: list[RunFile], stats, state, step: int, dt: float, final: bool = False
) -> None:
    """A frame for every file whose worlds are still running (``final``: for every file whose last frame is
    older than its end, at its end: its worlds are frozen since, so the frame shows the state they ended in)."""
    every = {x.name for x in protocol.frame_fields if not x.at}
    due = {
        x.name for f in files for x in protocol.frame_fields if x.at and due_snapshots(f, protocol, x, state, step, dt)
    }
    fields = frame_arrays(sim, protocol, every | due)
    phase = state.phase
    for f in files:
        if not final and f.done_step is not None and f.done_step < step:
            continue
        if final and not needs_final_frame(f, step, dt):
            continue
        at = f.done_step if final and f.done_step is not None else step
        a, b = f.particles
        per = {k: v[a:b] for k, v in fields.items()}
        st = {}
        if stats is not None:
            blocks = [stats.compute(w) for w in f.worlds]
            st = {s.name: np.stack([blk[s.name] for blk in blocks]) for s in protocol.frame_stats}
        f.writer.append_frame(at * dt, phase[f.worlds.start : f.worlds.stop], per, st)
        take_snapshots(f, protocol, fields, state, step, dt)


def due_snapshots(f: RunFile, protocol: Protocol, fld, state, step: int, dt: float) -> list[tuple[str, float]]:
    """The snapshots of the field ``fld`` (one with ``at`` times) due for file ``f`` at ``step``: the listed
    times after its phase's start that have passed and were not taken yet (none before the phase starts)."""
    p = protocol.phase_index(fld.phase)
    started = 0 if p == 0 else int(state.ended_at[f.worlds.start, p - 1])
    if p > 0 and started < 0:
        return []
    return [
        (fld.phase, t)
        for t in fld.at
        if (fld.phase, t) not in f.snapshots_taken and step >= started + int(round(t / dt))
    ]


def take_snapshots(f: RunFile, protocol: Protocol, fields, state, step: int, dt: float) -> None:
    """Whole fields recorded once per listed time after a phase's start (first frame at or after it)."""
    for fld in [x for x in protocol.frame_fields if x.at]:
        for key in due_snapshots(f, protocol, fld, state, step, dt):
            f.snapshots_taken.add(key)
            a, b = f.particles
            f.writer.append_snapshot(step * dt, {k: v[a:b] for k, v in fields.items()})


def frame_arrays(sim, protocol: Protocol, names: set[str]) -> dict[str, np.ndarray]:
    """Host copies of the frame fields in ``names`` (one synchronisation). Fields kept only for a
    snapshot are copied only when one is due: copying a whole dam break's positions and velocities at
    every frame cost as much as the steps between frames."""
    means = sim.take_means() if any(f.mode == "mean" for f in protocol.frame_fields) else {}
    st = sim.state
    out: dict[str, np.ndarray] = {}
    v = st.v.numpy() if names & {"velocity", "speed"} else None
    for f in protocol.frame_fields:
        if f.name in out or f.name not in names:
            continue
        if f.name == "position":
            out[f.name] = st.x64.numpy()
        elif f.name == "velocity":
            assert v is not None  # copied above: "velocity" is in names
            out[f.name] = v
        elif f.name == "speed":
            assert v is not None  # copied above: "speed" is in names
            out[f.name] = np.linalg.norm(v, axis=1)
        elif f.name in ("pressure", "density"):
            out[f.name] = (
                means[f.name] if f.mode == "mean" else (st.pressure if f.name == "pressure" else st.rho).numpy()
            )
        elif f.name == "boundary_distance":
            out[f.name] = boundary_distance(sim, protocol.boundary_distance_range * sim.physics.support_radius)
        else:
            raise ValueError(f"unknown frame field {f.name!r}; allowed: {sorted(FRAME_FIELDS)}")
    removed = sim.removed_mask() if out else None  # no copy off the device for a frame without fields
    if removed is not None and removed.any():  # taken out of the simulation: parked, not part of the fluid
        out = {k: np.where(removed.reshape((-1,) + (1,) * (v.ndim - 1)), np.nan, v) for k, v in out.items()}
    return out


def boundary_distance(sim, limit: float) -> np.ndarray:
    """Distance of every fluid particle to the nearest active boundary sample of its world, capped at
    ``limit`` [m] (positions placed at the world origins, which keep worlds farther apart than that)."""
    from scipy.spatial import cKDTree

    m = sim.model
    x = sim.state.x64.numpy() + sim.scene.origins()[sim.scene.fluid_worlds()]
    if m.n_boundary == 0:
        return np.full(x.shape[0], limit)
    active = m.b_active.numpy().astype(bool)
    xb = sim.scene.boundary_x[active] + sim.scene.origins()[m.boundary_world_host[active]]
    if xb.shape[0] == 0:
        return np.full(x.shape[0], limit)
    d, _ = cKDTree(xb).query(x, distance_upper_bound=limit)
    return np.minimum(d, limit)
