"""What ideal looks like, for the captions: by variable name (an experiment group may say it
differently), else the variable's own ``ideal`` attribute, else an honest note that none is declared.

A metric variable may carry an ``ideal`` attribute (plain text, e.g. "0 at all times"); the report
shows it, so a new experiment documents its figures without a change here.
"""

from __future__ import annotations

import xarray as xr

#: variable -> what an ideal method gives (the no-motion group and the quantities every run logs)
IDEALS: dict[str, str] = {
    "D_rel_series": "0 at all times: the particles do not drift along the wall (zeros, such as the first "
    "frame, are left out on the log axis)",
    "H_rel_series": "0 at all times: the height does not change",
    "H_shift_series": "0 at all times: the fluid neither sinks into the wall nor rises from it",
    "E_avg_series": "0 once relaxed: the fluid is at rest (zeros are left out on the log axis)",
    "p95_near_series": "a flat line: the pressure distribution does not change over time (sigma_p_near, its "
    "standard deviation, is 0)",
    "p95_bulk_series": "a flat line: steady pressures (sigma_p_bulk = 0)",
    "v95_near_series": "0 m/s: the column rests (sigma_v_near = 0)",
    "v95_bulk_series": "0 m/s: the column rests (sigma_v_bulk = 0)",
    "W_p_series": "0 Pa: pressures uniformly distributed on [0, p_max] (hydrostatic); a wall keeps the fluid "
    "about a spacing away, so even a perfect method stays above 0 here",
    "W_p_hydrostatic_series": "0 Pa: every particle has the hydrostatic pressure of its own depth",
    "hist_p_near": "a steady band from 0 to the bottom pressure, the same in every frame (horizontal stripes); "
    "spread over time is pressure noise at the wall",
    "hist_p_bulk": "uniform from 0 to the bottom pressure (hydrostatic, linear in depth), constant in time",
    "hist_v_near": "all particles in the lowest speed bin: nothing moves",
    "hist_v_bulk": "all particles in the lowest speed bin: nothing moves",
    "v_avg": "falls to 0 and stays there once the fluid has come to rest",
    "v_max": "falls to 0 and stays there once the fluid has come to rest",
    "density_error_mean": "0: the fluid keeps its rest density (the solver's tolerance bounds it)",
    "density_error_max": "0: no particle is compressed",
    "e_kin": "0 at rest; no growth without a driving force",
    "n_behind": "0: no particle behind a wall",
    "n_outside": "0: no particle leaves the domain",
}

#: group-specific wording (the same quantity means something else after a push)
GROUP_IDEALS: dict[tuple[str, str], str] = {
    ("tangential", "E_avg_series"): "constant at the start energy m v0^2 / 2: no artificial resistance (decay "
    "rate b = 0)",
    ("tangential", "H_rel_series"): "0 at all times: the fluid slides straight, with no artificial roughness",
}

UNDECLARED = "not declared for this quantity (an `ideal` attribute on the variable would be shown here)"


def ideal_of(experiment: str, name: str, var: xr.DataArray | None = None) -> str:
    """The experiment's own word first (the variable's ``ideal`` attribute), then this module's."""
    if var is not None and var.attrs.get("ideal"):
        return str(var.attrs["ideal"])
    group = experiment.split("_")[0]
    return GROUP_IDEALS.get((group, name)) or IDEALS.get(name, UNDECLARED)


def caption(what: str, ideal: str, note: str = "") -> str:
    """'<what>. Ideal: <ideal>.' with an optional note."""
    what = what.rstrip(".")
    text = f"{what[:1].upper()}{what[1:]}. Ideal: {ideal.rstrip('.')}."
    return f"{text} {note}" if note else text
