"""``sphbench report`` end to end: check every input, read and select the runs, compute the ratings and
use-case scores, plan the figures, draw those whose inputs changed, write the page twice (HTML and
Markdown) and the manifest.

Nothing is written before every input has been checked: a bad option, file or store is a ConfigError
(exit 2) and leaves the report folder as it was. Figures are written atomically, then the pages, then the
manifest; a report interrupted half way leaves complete files, and its next run redraws only what is
missing.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

from sphbench import __version__
from sphbench.atomic import write_text
from sphbench.errors import ConfigError
from sphbench.report.cache import Manifest, digest_text
from sphbench.report.figures import group_figures
from sphbench.report.makers import FigureSpec
from sphbench.report.page import FigureBlock, Items, Page, Paragraph, Section
from sphbench.report.runs import RunGroup
from sphbench.results.ratings import (
    MEASURES_FILE,
    REFERENCE_FILE,
    RatingsTable,
    load_measures,
    load_paper_tables,
    load_ratings,
    ratings_from_runs,
)
from sphbench.results.selection import Selection

#: the pages a report writes (and the only top-level files besides the manifest it may overwrite)
PAGES = ("index.html", "index.md")

#: bump to redraw every cached figure (a change shared by all makers, e.g. the style)
FIGURES_VERSION = 1


@dataclass
class ReportOptions:
    runs: Path = Path("runs")
    out: Path = Path("reports")
    name: str | None = None  # default: the run store's folder name
    selection: Selection = field(default_factory=Selection)
    selection_text: str = ""  # how the user selected, for the page (e.g. "--select 1a2b")
    measures: Path | None = None
    weights: list[str] = field(default_factory=list)  # extra use cases: files or shipped names
    compare: str | None = None  # 'reference' or a ratings file
    force: bool = False  # redraw every figure
    dpi: int = 110
    registered: list[str] = field(default_factory=list)  # experiments installed (to name those not run)


@dataclass
class ReportResult:
    folder: Path
    html: Path
    markdown: Path
    figures: int
    drawn: int
    reused: int
    removed: int
    runs: int
    seconds: float
    warnings: list[str]
    #: figures that could not be drawn ("path (cause)"); the report is written, the command fails
    failed: list[str] = field(default_factory=list)


def report_name(options: ReportOptions) -> str:
    name = options.name if options.name is not None else (Path(options.runs).absolute().name or "runs")
    if not name or name in (".", "..") or any(c in name for c in "/\\") or name.startswith("."):
        raise ConfigError(
            f"--name {name!r}: give a plain folder name (no '/', not starting with '.'), e.g. --name baseline"
        )
    return name


def _use_cases(extra: list[str]) -> list:
    from sphbench.results.score import load_weights
    from sphbench.shipped import find_weights, shipped_weights

    paths = list(shipped_weights().values())
    for value in extra:
        path = find_weights(value)
        if path.resolve() not in [p.resolve() for p in paths]:
            paths.append(path)
    return [load_weights(p) for p in paths]


def build_report(options: ReportOptions, on_figure: Callable[[int, int, str], None] | None = None) -> ReportResult:
    """Write ``<out>/<name>/index.html``, ``index.md``, ``figures/`` and ``manifest.json``.
    ``on_figure(k, total, title)`` is called before each figure is drawn or reused."""
    from sphbench.report.runs import load_store
    from sphbench.run.preflight import check_output_dir
    from sphbench.shipped import find_ratings

    started = time.perf_counter()
    name = report_name(options)
    folder = Path(options.out) / name
    check_output_dir(folder, "report folder")
    measures = load_measures(options.measures or MEASURES_FILE)
    cases = _use_cases(options.weights)
    reference_path = find_ratings(options.compare) if options.compare else None
    reference = load_ratings(reference_path) if reference_path is not None else None
    paper = None
    if reference_path is not None and reference_path.resolve() == REFERENCE_FILE.resolve():
        paper = load_paper_tables()  # the paper's own per-experiment numbers, beside the measured ones
    manifest = Manifest(folder)
    foreign = manifest.foreign_pages(PAGES)
    if foreign:
        raise ConfigError(
            f"report folder {folder} holds {' and '.join(foreign)} that sphbench did not write (or "
            "that changed since it did); nothing was written. Give another --out or --name, or move "
            "those files away"
        )
    view = load_store(Path(options.runs), options.selection, manifest.file_digest)
    try:
        ours = ratings_from_runs([r.record for r in view.runs], measures, name=f"runs in {options.runs}")
        page, specs, warnings = _page(view, ours, measures, cases, reference, options, manifest, paper)
        drawn = reused = 0
        failed: list[str] = []
        blocks: dict[str, FigureBlock] = {}
        for k, (spec, section) in enumerate(specs):
            rel = f"figures/{spec.slug}.png"
            if on_figure is not None:
                on_figure(k, len(specs), spec.title)
            key = digest_text(
                FIGURES_VERSION, __version__, _mpl_version(), options.dpi, spec.maker, spec.slug, spec.inputs
            )
            if not options.force and manifest.is_fresh(rel, key):
                reused += 1
            else:
                try:
                    _draw(spec, folder / rel, options.dpi)
                except Exception as exc:  # noqa: BLE001 - one bad figure must not lose the whole report
                    cause = f"{type(exc).__name__}: {exc}"
                    failed.append(f"{rel} ({cause})")
                    if manifest.keep_previous(rel):  # the old copy stays until a new one replaces it
                        section.add(
                            Paragraph(
                                f"The figure '{spec.title}' could not be redrawn ({cause}); the "
                                "copy shown is from an earlier report."
                            )
                        )
                        blocks[spec.slug] = FigureBlock(rel, spec.title, spec.caption)
                        section.add(blocks[spec.slug])
                    else:
                        section.add(Paragraph(f"The figure '{spec.title}' could not be drawn: {cause}."))
                    continue
                drawn += 1
            manifest.record(rel, key, spec.shows)
            blocks[spec.slug] = FigureBlock(rel, spec.title, spec.caption)
            section.add(blocks[spec.slug])
        removed = 0
        for rel in manifest.stale_figures():
            stale = folder / rel
            if stale.is_file():
                stale.unlink()
                removed += 1
        from sphbench.report.html import render_html
        from sphbench.report.markdown import render_markdown

        html, md = folder / "index.html", folder / "index.md"
        write_text(html, render_html(page))
        write_text(md, render_markdown(page))
        for page_name in PAGES:
            manifest.record_page(page_name)
        used = {str(Path(r.path).absolute()) for r in view.runs} | {str(p.absolute()) for p in _sweep_paths(view)}
        manifest.save(used)
    finally:
        view.close()
    return ReportResult(
        folder,
        html,
        md,
        len(specs),
        drawn,
        reused,
        removed,
        len(view.runs),
        time.perf_counter() - started,
        warnings,
        failed,
    )


def _preset_text(view) -> str:
    """Which presets made the shown runs (the run files' ``preset`` attribute: set where a preset's overrides
    changed the run; the others are at the paper's sizes)."""
    made: dict[str, list[str]] = {}
    for run in view.runs:
        if run.record.preset:
            where = f"{run.record.experiment}{'-' + run.record.variant if run.record.variant else ''}"
            made.setdefault(run.record.preset, [])
            if where not in made[run.record.preset]:
                made[run.record.preset].append(where)
    if not made:
        return "Preset: paper (every run at the paper's sizes)."
    parts = [f"{name} ({', '.join(sorted(exps))})" for name, exps in sorted(made.items())]
    return f"Preset: {'; '.join(parts)}; every other run at the paper's sizes."


def _mpl_version() -> str:
    import matplotlib

    return matplotlib.__version__


def _draw(spec: FigureSpec, path: Path, dpi: int) -> None:
    from sphbench.report.style import save_png

    fig = spec.draw()
    try:
        save_png(fig, path, dpi)
    finally:
        fig.clear()


def _sweep_paths(view) -> list[Path]:
    from sphbench.report.sweeps import KINDS, find

    return [p for kind in KINDS for p in find(view.root, kind)[0]]


def _page(
    view,
    ours: RatingsTable,
    measures,
    cases,
    reference: RatingsTable | None,
    options: ReportOptions,
    manifest: Manifest,
    paper: dict | None = None,
) -> tuple[Page, list[tuple[FigureSpec, Section]], list[str]]:
    from sphbench.report import overview, sweeps, tables
    from sphbench.results.score import score

    specs: list[tuple[FigureSpec, Section]] = []
    warnings: list[str] = [f"left out: {note}" for note in view.skipped]
    when = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    import matplotlib

    selection = options.selection_text or "none (the store holds one setup per experiment)"
    intro = [
        Paragraph(
            f"Run store {Path(options.runs).absolute()}: {len(view.records)} run file(s), "
            f"{len(view.runs)} shown (one setup per experiment and variant and one run per method, the "
            f"runs `sphbench score` rates). Selection: {selection}. {_preset_text(view)} Generated "
            f"{when} by sphbench {__version__} (matplotlib {matplotlib.__version__})."
        )
    ]

    rating = Section("Rating table")
    rating.add(
        Paragraph(
            f"{ours.description}. Rows are the paper's motion x configuration; each is the mean of "
            "the scores of the measures that feed it (sphbench/data/measures.toml or --measures)."
        ),
        tables.rating_table(ours),
    )
    specs.append((overview.ratings_figure(ours, reference), rating))

    use = Section("Use cases")
    results = []
    for w in cases:
        result = score(w, ours)
        ref_result = score(w, reference) if reference is not None else None
        results.append((result, ref_result))
        sub = use.sub(f"Use case: {w.name}")
        winner = result.winner or "none (a weighted row was not run for every method)"
        text = f"{w.description}. Winner from the runs shown: {winner}."
        if ref_result is not None:
            text += f" Winner in {ref_result.ratings.name}: {ref_result.winner}."
        sub.add(Paragraph(text), tables.use_case_table(result, ref_result))
        if result.warnings:
            sub.add(Items(result.warnings))
    if (fig := overview.use_case_figure(results)) is not None:
        specs.append((fig, use))
    else:
        use.add(
            Paragraph(
                "No use-case total can be formed yet: every use case weights a row whose experiments "
                "have not been run for all methods (see the rating table)."
            )
        )

    comparison = Section("Compared with the published ratings")
    if reference is None:
        comparison.add(Paragraph("Not requested: pass --compare reference (the paper's Table 8) or a ratings file."))
    else:
        comparison.add(
            Paragraph(f"{reference.name}: {reference.description}. {reference.citation}".strip()),
            tables.rating_table(reference, "The reference table as published; ★ best of the row."),
            tables.comparison_table(ours, reference),
        )

    experiments = Section("Experiments")
    shown = {g.experiment for g in view.groups}
    missing = [e for e in options.registered if e not in shown]
    if missing:
        experiments.add(
            Paragraph("Installed experiments with no run in this selection (not run): " + ", ".join(missing) + ".")
        )
    for group in view.groups:
        sec = experiments.sub(f"{group.title}")
        setups = sorted({r.record.setup for r in group.runs})
        sec.add(
            Paragraph(
                f"{len(group.runs)} method(s): {', '.join(r.method for r in group.runs)}; setup "
                f"{', '.join(setups)}; run config hashes {', '.join(r.hash12 for r in group.runs)}."
            )
        )
        troubled = [_trouble(r) for r in group.runs if r.status != "ok"]
        if troubled:
            notes = []
            if any(r.status == "unstable" for r in group.runs):
                notes.append(
                    "An unstable run has no metrics; it scores as the worst in every measure (or is left "
                    "out, by measures.toml's 'unstable')."
                )
            if any(not r.record.rated for r in group.runs):
                notes.append(
                    "A run that did not reach a phase (status incomplete, or capped: its relaxation hit "
                    "its cap) or ended in an error is never scored: the rows it feeds say so."
                )
            sec.add(Paragraph("Not ok: " + "; ".join(troubled) + ". " + " ".join(notes)))
        metric_rows = tables.metric_table(group, ours, measures)
        sec.add(metric_rows if metric_rows.rows else Paragraph("No scalar metrics in these runs."))
        if paper is not None:
            beside = tables.paper_metric_table(group, paper)
            sec.add(beside if beside is not None else Paragraph("The paper publishes no values for this experiment."))
        drawn = RunGroup(group.experiment, group.variant, [r for r in group.runs if r.status != "error"])
        for spec in _unique(group_figures(drawn)) if drawn.runs else []:
            specs.append((spec, sec))

    timing = Section("Run times")
    timing.add(tables.run_time_table(view))
    specs.append((overview.speed_figure(view), timing))

    sweep_sections = []
    for kind, (folder, title, command) in sweeps.KINDS.items():
        sec = Section(f"{title} ({command})")
        found, notes = sweeps.find(view.root, kind)
        warnings.extend(notes)
        if not found:
            sec.add(
                Paragraph(
                    f"Not run: no {kind} results in {Path(view.root) / folder} (NetCDF files with "
                    f'sphbench_kind = "{kind}", written by {command}).'
                )
            )
        for path in found:
            info = sweeps.describe(path, manifest.file_digest(path))
            sub = sec.sub(str(path.relative_to(view.root)))
            if info.layout:
                sub.add(
                    sweeps.made_by(info),
                    *(sweeps.stress_blocks(info) if info.layout == "stress" else sweeps.bench_blocks(info)),
                )
                specs.append((sweeps.layout_figure(kind, info, view.root), sub))
                continue
            if info.attrs:
                sub.add(sweeps.attribute_table(info))
            if info.scalars:
                sub.add(sweeps.scalar_table(info))
            if info.skipped:
                sub.add(
                    Paragraph(
                        "Not drawn (more than two dimensions, not numeric, or past the panel limit): "
                        + ", ".join(info.skipped)
                        + "."
                    )
                )
            if (sweep_spec := sweeps.figure(kind, info, view.root)) is not None:
                specs.append((sweep_spec, sub))
        sweep_sections.append(sec)

    runs = Section("Runs shown")
    runs.add(tables.runs_table(view))
    if view.left_out:
        runs.add(
            Paragraph(
                f"{len(view.left_out)} other run file(s) in the store were not selected (another setup or "
                "config, or an older copy of the same config):"
            ),
            Items([str(r.path) for r in view.left_out]),
        )
    if view.skipped:
        runs.add(
            Paragraph("Files left out because they are not readable run files of this schema:"), Items(view.skipped)
        )
    sections = [rating, use, comparison, experiments, timing, *sweep_sections, runs]
    return Page(f"sphbench report: {report_name(options)}", intro, sections), specs, warnings


def _trouble(run) -> str:
    """'PB+DFSPH: incomplete (did not reach: push; <reason>)' and the like."""
    rec = run.record
    if run.status == "error":
        return f"{run.method}: error (the run stopped before it finished; its partial file {rec.path.name} is kept)"
    why = rec.not_rated_reason
    detail = rec.unreached_reason or (run.ds.attrs.get("unstable_reason") if run.status == "unstable" else "")
    parts = [p for p in (why, detail) if p]
    return f"{run.method}: {run.status}" + (f" ({'; '.join(parts)})" if parts else "")


def _unique(specs: list[FigureSpec]) -> list[FigureSpec]:
    seen: set[str] = set()
    out = []
    for spec in specs:
        slug, k = spec.slug, 2
        while slug in seen:
            slug, k = f"{spec.slug}_{k}", k + 1
        seen.add(slug)
        spec.slug = slug
        out.append(spec)
    return out
