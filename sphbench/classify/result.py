"""Shares of particle-time per row, the weights file they make, and the figure.

The weights file is what ``sphbench score --weights`` reads (sphbench/results/score.py: ``name``, ``description`` and a
``[weights]`` table, nothing else). The thresholds and the full shares go into the same file as comment
lines starting with ``#: ``; stripped of that prefix they are TOML again (:func:`read_provenance`), so the file
says how its weights were measured without the score loader seeing anything it does not know.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sphbench.classify.core import ROWS, Thresholds
from sphbench.errors import ConfigError

#: decimals of the written weights (they are made to sum to exactly 1 at this precision)
DECIMALS = 4
PROVENANCE = "#: "


@dataclass
class Classified:
    """Particles per row and frame of one or more sequences, and what produced them."""

    name: str
    sources: list[str]
    thresholds: Thresholds
    times: np.ndarray  # (F,) frame times (of their own sequence)
    time_unit: str
    counts: np.ndarray  # (F, 12) particles per row and frame
    frame_weight: np.ndarray  # (F,) time each frame stands for
    total: np.ndarray  # (F,) particles simulated per frame (classified or not)
    notes: list[str] = field(default_factory=list)

    @property
    def particle_time(self) -> np.ndarray:
        """Particle-time per row (frame weight x particles), shape (12,)."""
        return (self.counts * self.frame_weight[:, None]).sum(axis=0)

    @property
    def shares(self) -> np.ndarray:
        pt = self.particle_time
        s = pt.sum()
        return pt / s if s > 0 else np.zeros(len(ROWS))

    @property
    def near_fraction(self) -> float:
        """Fraction of all particle-time that is within reach of a boundary (the classified part)."""
        full = float((self.total * self.frame_weight).sum())
        return float(self.particle_time.sum()) / full if full > 0 else float("nan")

    def frame_shares(self) -> np.ndarray:
        n = self.counts.sum(axis=1, keepdims=True)
        return np.divide(self.counts, n, out=np.zeros(self.counts.shape), where=n > 0)


def rounded_weights(shares: np.ndarray, decimals: int = DECIMALS) -> dict[str, float]:
    """Shares rounded to ``decimals`` that sum to exactly 1 (largest-remainder rounding); rows that round to
    0 are left out (the score would otherwise need their ratings for nothing)."""
    unit = 10**decimals
    raw = np.asarray(shares, dtype=np.float64) * unit
    base = np.floor(raw).astype(np.int64)
    short = int(unit - base.sum())
    order = np.argsort(-(raw - base), kind="stable")
    base[order[:short]] += 1
    return {row: int(b) / unit for row, b in zip(ROWS, base, strict=True) if b > 0}


def _toml_value(v: object) -> str:
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(round(v, 8)) if math.isfinite(v) else '"nan"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return str(v)


def weights_toml(c: Classified) -> str:
    weights = rounded_weights(c.shares)
    top = sorted(weights.items(), key=lambda kv: -kv[1])[:3]
    desc = (
        f"Measured by sphbench classify ({len(c.sources)} input(s), {len(c.times)} frames): "
        + ", ".join(f"{r} {w:.0%}" for r, w in top)
        + f"; {c.near_fraction:.0%} of the particle-time is within reach of a boundary"
    )
    pt = c.particle_time
    lines = [
        f"name = {_toml_value(c.name)}",
        f"description = {_toml_value(desc)}",
        "",
        "# How these weights were measured (`sphbench score` reads only name, description and [weights]).",
        "# Lines starting with '#: ' are TOML once that prefix is removed (sphbench.classify.read_provenance).",
        f"{PROVENANCE}[classify]",
        f"{PROVENANCE}sources = {_toml_value(c.sources)}",
        f"{PROVENANCE}frames = {len(c.times)}",
        f"{PROVENANCE}time_unit = {_toml_value(c.time_unit)}",
        f"{PROVENANCE}near_boundary_fraction = {_toml_value(float(c.near_fraction))}",
        f"{PROVENANCE}[classify.thresholds]",
    ]
    lines += [
        f"{PROVENANCE}{k} = {_toml_value(float(v) if isinstance(v, float) else v)}"
        for k, v in c.thresholds.as_dict().items()
    ]
    lines.append(f"{PROVENANCE}[classify.shares]")
    lines += [f'{PROVENANCE}"{row}" = {_toml_value(float(s))}' for row, s in zip(ROWS, c.shares, strict=True)]
    lines.append(f"{PROVENANCE}[classify.particle_time]")
    lines += [f'{PROVENANCE}"{row}" = {_toml_value(float(s))}' for row, s in zip(ROWS, pt, strict=True)]
    for note in c.notes:
        lines.append(f"# note: {note}")
    lines += ["", "[weights]"] + [f'"{row}" = {w}' for row, w in weights.items()]
    return "\n".join(lines) + "\n"


def read_provenance(path: Path) -> dict:
    """The ``[classify]`` table (sources, thresholds, shares) of a weights file written by classify."""
    import tomllib

    text = Path(path).read_text()
    body = "\n".join(line[len(PROVENANCE) :] for line in text.splitlines() if line.startswith(PROVENANCE))
    if not body:
        raise ConfigError(f"weights file {path} was not written by sphbench classify (no '#: ' lines)")
    return tomllib.loads(body)["classify"]


def figure_png(c: Classified) -> bytes:
    """Two panels: the share of particle-time per row (bars), and each row's share of the classified
    particles per frame over time (stacked)."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shares = c.shares
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 4), gridspec_kw={"width_ratios": [1, 1.4]})
    colours = plt.get_cmap("tab20")(np.linspace(0, 1, len(ROWS)))
    ax0.barh(range(len(ROWS)), shares, color=colours)
    ax0.set_yticks(range(len(ROWS)), ROWS, fontsize=8)
    ax0.invert_yaxis()
    ax0.set_xlabel("share of particle-time near a boundary")
    ax0.set_xlim(0, 1)
    for k, s in enumerate(shares):
        if s > 0:
            ax0.text(min(s + 0.01, 0.85), k, f"{s:.1%}", va="center", fontsize=7)
    per = c.frame_shares()
    used = [k for k in range(len(ROWS)) if shares[k] > 0]
    if len(c.times) > 1 and used:
        order = np.argsort(c.times, kind="stable") if len(c.sources) == 1 else np.arange(len(c.times))
        t = c.times[order] if len(c.sources) == 1 else np.arange(len(c.times))
        ax1.stackplot(t, per[order][:, used].T, labels=[ROWS[k] for k in used], colors=colours[used])
        ax1.set_xlabel(f"time [{c.time_unit}]" if len(c.sources) == 1 else "frame (inputs one after another)")
        ax1.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    else:
        ax1.text(0.5, 0.5, "one frame: no time series", ha="center", va="center", transform=ax1.transAxes)
    ax1.set_ylim(0, 1)
    ax1.set_ylabel("share of the classified particles")
    fig.suptitle(f"{c.name}: motion and configuration at the boundary", fontsize=10)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return buf.getvalue()
