"""Shared pieces of the command line: the typer app, consoles, error exit and small renderers.

Exit codes (README, "Exit codes"): 0 ok; 1 some matrix entries could not start; 2 bad input (nothing
was written); 3 a run was unstable; 4 an internal error (a bug, or a failure outside the input such as
a full disk); 130 interrupted. Every message is printed literally: the consoles interpret no markup and
no emoji codes, so names like ``[dfsph]`` or ``run[v2].toml`` come out as typed; colour is added only
through :class:`rich.text.Text` styles.
"""

from __future__ import annotations

import functools
import sys
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any, NoReturn

import typer
from rich.console import Console
from rich.table import Table
from rich.text import Text

from sphbench.errors import SphbenchError

EXIT_OK = 0
EXIT_NOT_STARTED = 1
EXIT_BAD_INPUT = 2
EXIT_UNSTABLE = 3
EXIT_INTERNAL = 4
EXIT_INTERRUPTED = 130
EXIT_TERMINATED = 143  # 128 + SIGTERM, as shells report it


class Terminated(KeyboardInterrupt):
    """SIGTERM (what ``timeout``, batch schedulers and systemd send), raised where Ctrl-C would be, so that
    it unwinds the same way: locks released, worker processes stopped, one message."""


def _raise_terminated(signum: int, frame: object) -> None:
    raise Terminated()


def handle_sigterm_like_sigint() -> None:
    import signal

    signal.signal(signal.SIGTERM, _raise_terminated)


# Plain (click-style) help: typer's rich help mode reads "[dask]" in help texts as markup and drops it, and
# labels every flag "<bool>"; the plain mode prints texts as written and is faster to start.
app = typer.Typer(
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
    context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 120},
    help="sphbench: benchmark SPH pressure solvers and boundary handling methods.",
)


def _width(stream) -> int | None:
    """Rich's width for a stream: the terminal's on a terminal (None: rich measures it); elsewhere (a pipe,
    a file, CI's log) wide enough that no table column or name is cut to 80 columns."""
    try:
        return None if stream.isatty() else 400
    except (AttributeError, ValueError):
        return 400


console = Console(markup=False, emoji=False, width=_width(sys.stdout))
err_console = Console(stderr=True, markup=False, emoji=False, highlight=False, width=_width(sys.stderr))

#: set by the global --debug flag for the current invocation
state: dict[str, Any] = {"debug": False}
#: where the CLI's registry finds its entry points (None: the installed packages); tests inject fakes
registry_source = None


def _print_version(value: bool) -> None:
    if value:
        from importlib.metadata import PackageNotFoundError, version

        try:
            typer.echo(f"sphbench {version('sphbench')}")
        except PackageNotFoundError:  # a source tree on the path, not installed
            typer.echo("sphbench (not installed: version unknown)")
        raise typer.Exit()


@app.callback()
def _global_options(
    debug: bool = typer.Option(False, "--debug", help="on an error, also print the Python traceback (for developers)"),
    version: bool = typer.Option(
        False, "--version", callback=_print_version, is_eager=True, help="print sphbench's version and exit"
    ),
) -> None:
    """sphbench: benchmark SPH pressure solvers and boundary handling methods."""
    state["debug"] = debug


def _print_traceback() -> None:
    if state["debug"] and sys.exc_info()[0] is not None:
        err_console.print(traceback.format_exc().rstrip())


#: the longest message printed: a value echoed back (an array of 10^5 items, a huge string) is cut in the middle
MAX_MESSAGE = 1500


def bounded(message: str, limit: int = MAX_MESSAGE) -> str:
    """``message`` cut in the middle to at most about ``limit`` characters, saying how much was left out."""
    message = str(message)
    if len(message) <= limit:
        return message
    keep = limit // 2
    return f"{message[:keep]} ... ({len(message) - 2 * keep} characters left out) ... {message[-keep:]}"


def _fail(message: str, code: int = EXIT_BAD_INPUT) -> NoReturn:
    """Print one literal error paragraph (with --debug: the traceback first) and exit."""
    _print_traceback()
    err_console.print(Text.assemble(("error: ", "bold red"), bounded(message)), soft_wrap=True)
    raise typer.Exit(code=code)


#: errno -> (what it means for the user, exit code): the machine's or the input's fault, not a bug
ENVIRONMENT_ERRORS = {
    "ENOSPC": ("the disk is full", EXIT_INTERNAL),
    "EDQUOT": ("the disk quota is exhausted", EXIT_INTERNAL),
    "EROFS": ("the file system is read-only", EXIT_INTERNAL),
    "EACCES": ("permission denied", EXIT_BAD_INPUT),
    "EPERM": ("operation not permitted", EXIT_BAD_INPUT),
    "ENAMETOOLONG": ("a file name is longer than the file system allows", EXIT_BAD_INPUT),
    "EMFILE": ("too many open files", EXIT_INTERNAL),
}


def _os_error_in(exc: BaseException) -> OSError | None:
    """The first OSError with an errno in ``exc``'s chain (causes and contexts)."""
    seen: set[int] = set()
    current: BaseException | None = exc
    while current is not None and id(current) not in seen:
        seen.add(id(current))
        if isinstance(current, OSError) and current.errno is not None:
            return current
        current = current.__cause__ or current.__context__
    return None


def environment_error(exc: BaseException) -> tuple[str, int] | None:
    """A one-line message and exit code for a failure that is the machine's or the input's (a full disk, a
    read-only folder, a name too long, a nesting too deep, a number too large), or None for a real bug."""
    import errno as errno_names

    os_error = _os_error_in(exc)
    if os_error is not None:
        name = errno_names.errorcode.get(os_error.errno or 0, "")
        if name in ENVIRONMENT_ERRORS:
            what, code = ENVIRONMENT_ERRORS[name]
            where = f" ({os_error.filename})" if os_error.filename else ""
            return f"{what}{where}: {os_error.strerror or os_error}", code
    text = str(exc)
    if isinstance(exc, RuntimeError) and ("HDF error" in text or "NetCDF" in text):
        return (
            f"a NetCDF/HDF5 file could not be written or read ({text}); the usual causes are a full disk or a "
            "read-only folder",
            EXIT_INTERNAL,
        )
    if isinstance(exc, RecursionError):
        return "the input is nested too deeply to read (a TOML file or value with thousands of levels)", EXIT_BAD_INPUT
    if isinstance(exc, OverflowError):
        return f"a number in the input is too large ({text}); numbers must fit a 64-bit float", EXIT_BAD_INPUT
    if isinstance(exc, UnicodeEncodeError):
        return (
            f"the terminal cannot show a character ({exc.reason}); set a UTF-8 locale, e.g. LANG=C.UTF-8",
            EXIT_INTERNAL,
        )
    return None


def _warn(message: str) -> None:
    err_console.print(Text.assemble(("warning: ", "yellow"), str(message)), soft_wrap=True)


def command(*args: Any, **kwargs: Any) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """``app.command`` with one error policy for every command: a :class:`SphbenchError` is bad input
    (exit 2), Ctrl-C exits 130, anything else is an internal error (exit 4); none prints a traceback
    unless --debug is given."""

    def decorate(fn: Callable[..., Any]) -> Callable[..., Any]:
        @functools.wraps(fn)
        def guarded(*a: Any, **kw: Any) -> Any:
            try:
                return fn(*a, **kw)
            except (typer.Exit, typer.Abort):
                raise
            except SphbenchError as exc:
                _fail(str(exc))
            except KeyboardInterrupt as exc:
                # what is true of every command: finished run files are complete (written atomically); a run
                # that was being computed stays as its .nc.partial, marked partial, which no command reads
                # as a result and the next run of the same setup continues from (sphbench.run.resume)
                _fail(
                    f"{'terminated' if isinstance(exc, Terminated) else 'interrupted'}; finished run files are "
                    "complete, and a run that was being computed is left only as its .nc.partial file (marked "
                    "partial, never read as a result; the next run of it continues from its last checkpoint)",
                    EXIT_TERMINATED if isinstance(exc, Terminated) else EXIT_INTERRUPTED,
                )
            except Exception as exc:  # noqa: BLE001 - the one place that turns any failure into a message
                known = environment_error(exc)
                if known is not None:
                    _fail(known[0], known[1])
                _fail(
                    f"internal error: {type(exc).__name__}: {exc} (rerun with --debug for the traceback; "
                    "please report it)",
                    EXIT_INTERNAL,
                )

        return app.command(*args, **kwargs)(guarded)

    return decorate


def _registry():
    from sphbench.registry import Registry

    return Registry() if registry_source is None else Registry(source=registry_source)


def _raw_config(
    config: Path | None,
    solver: str | None,
    boundary: str | None,
    exp: str | None,
    variant: str | None,
    device: str | None,
    sets: list[str],
) -> dict[str, Any]:
    from sphbench.config import apply_override, parse_override, read_toml
    from sphbench.shipped import find_config

    raw: dict[str, Any] = read_toml(find_config(config)) if config else {}
    for key, value in (
        ("solver", solver),
        ("boundary", boundary),
        ("experiment", exp),
        ("variant", variant),
        ("device", device),
    ):
        if value is not None:
            raw[key] = value
    for item in sets:
        path, value = parse_override(item)
        apply_override(raw, path, value)
    return raw


def _status_text(status: str) -> Text:
    return Text(status, style="green" if status in ("ok", "skipped-ok") else "red")


def _print_summary(summary: dict[str, Any], path: Path, skipped: bool) -> None:
    title = f"{summary['experiment']} {summary['variant'] or ''} - {summary['boundary']}+{summary['solver']}"
    table = Table(title=title.replace("  ", " "), show_header=True, header_style="bold")
    table.add_column("metric")
    table.add_column("value", justify="right")
    table.add_column("units")
    for name, m in summary["metrics"].items():
        table.add_row(name, f"{m['value']:.6g}", m["units"])
    console.print(table)
    status = summary["status"]
    why = summary.get("unstable_reason") or summary.get("unreached_reason")  # unstable, or incomplete / capped
    reason = f": {why}" if why else ""
    # soft_wrap: one line each, also when piped (rich would break them at 80 columns, inside the path)
    console.print(
        Text.assemble(
            _status_text(status),
            f"{reason}  {summary['steps']} steps, "
            f"{summary['simulated_time_s']:.3f} s simulated, "
            f"{summary['steps_per_second']:.0f} steps/s on {summary['device']}",
        ),
        soft_wrap=True,
    )
    if summary.get("stability") and summary["stability"] != "stable" and status != "unstable":
        # the class sphbench stress gives this file at the default bounds (sphbench.run.stability)
        console.print(
            Text.assemble(
                "stability: ", Text(summary["stability"], style="yellow"), f": {summary.get('stability_reason') or ''}"
            ),
            soft_wrap=True,
        )
    console.print(f"{'reused' if skipped else 'wrote'} {path}", soft_wrap=True)


def _split(value: str | None, option: str) -> list[str] | None:
    """A comma-separated option: None if not given; an error if given but naming nothing (``--exp ,``);
    repeated names are kept once, in order."""
    if value is None:
        return None
    names = list(dict.fromkeys(v.strip() for v in value.split(",") if v.strip()))
    if not names:
        raise SphbenchError(f"{option} {value!r} names nothing; give comma-separated names or leave the option out")
    return names


def _fmt(v: float) -> str:
    import math

    return "missing" if not math.isfinite(v) else f"{v:.2f}"


# -- the executor's options, shared by every sweep command ----------------------------------------------
def workers_option():
    return typer.Option(
        None,
        "--workers",
        min=1,
        help="worker processes (default: one per CPU core for CPU runs, "
        "one per GPU for CUDA runs; more than the GPUs put several on a card; 1: in this process). "
        "With --dask: the LocalCluster's workers",
    )


def scheduler_option():
    return typer.Option(
        None,
        "--scheduler",
        help="run on a Dask cluster: address of its running scheduler, e.g. "
        "tcp://host:8786 (the run store must be a folder every worker can write)",
    )


def dask_option():
    return typer.Option(
        False,
        "--dask",
        help="run on a Dask LocalCluster of --workers processes started here (needs pip install 'sphbench[dask]')",
    )


def claimed_option():
    return typer.Option(
        "wait",
        "--claimed",
        help="a run another sphbench process is computing: wait for its file "
        "and reuse it (wait), or report it as claimed and go on (skip)",
    )


def claim_timeout_option():
    return typer.Option(
        None,
        "--claim-timeout",
        metavar="SECONDS",
        help="with --claimed wait: wait at most this long for a run another process is computing, then report "
        "it as claimed (default: as long as its holder is alive; a lock counts as stale by the rule in the README)",
    )


def executor_options(
    workers: int | None, scheduler: str | None, dask: bool, claimed: str, claim_timeout: float | None = None
) -> dict[str, Any]:
    """The options as :class:`sphbench.sweeps.executor.Executor` keywords, checked before any work."""
    import math

    from sphbench.sweeps.executor import check_options

    check_options(workers, scheduler, dask, claimed)
    if claim_timeout is not None and not (math.isfinite(claim_timeout) and claim_timeout >= 0):
        _fail(f"--claim-timeout {claim_timeout!r}: must be a number of seconds >= 0")
    if claim_timeout is not None and claimed != "wait":
        _fail("--claim-timeout applies to --claimed wait only (with --claimed skip a claimed run is not waited for)")
    out: dict[str, Any] = {"workers": workers, "scheduler": scheduler, "dask": dask, "claimed": claimed}
    if claim_timeout is not None:
        out["claim_timeout"] = claim_timeout
    return out


def sweep_experiments(exp: str | None, limit: int, verb: str) -> list[str]:
    """The --exp list of a sweep command, and its --limit, checked before any work (``verb``: what the
    command does with them, for the message)."""
    if limit < 0:
        _fail(f"--limit {limit}: must be >= 0")
    experiments = _split(exp, "--exp")
    if not experiments:
        _fail(f"no experiment given: --exp names the experiments to {verb}, e.g. --exp no_motion_sheet")
    return experiments


def warn_plan(runs, combos) -> None:
    """A planned sweep's warnings, each once: those of its runs (``None`` where a run cannot be made), then
    the combinations that cannot run."""
    warnings: list[str] = []
    for run in runs:
        if run is not None:
            warnings.extend(w for w in run.warnings if w not in warnings)
    for w in warnings:
        _warn(w)
    for c in combos:
        if c.error:
            _warn(f"{c.label} cannot run: {c.error}")


def confirm_sweep(what: str, total: int, limit: int, yes: bool, interactive: bool) -> None:
    """Before a sweep of ``total`` runs to compute (``what`` says which): above ``limit`` and without
    ``yes`` ask a person (``interactive``), or stop with exit code 2 where nobody can answer."""
    if total <= limit or yes:
        return
    if not interactive:
        _fail(
            f"the sweep needs {what}, more than --limit {limit}; pass --yes to run it (or raise --limit), "
            "or reduce the axes or combinations; nothing was run",
            EXIT_BAD_INPUT,
        )
    if not typer.confirm(f"The sweep needs {what} (more than --limit {limit}). Run it?", default=False, err=True):
        _fail("not confirmed; nothing was run", EXIT_BAD_INPUT)


def json_plain(value):
    """``json.dumps`` default for sweep documents: NaN and inf as null, numpy scalars as numbers."""
    import math

    if isinstance(value, float) and not math.isfinite(value):
        return None
    if hasattr(value, "item"):
        return value.item()
    return str(value)
