"""``uasim sweep``: Monte Carlo trade studies over sensor suites, aircraft, missions and forests."""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Callable, Iterator

import click


@click.group()
def sweep() -> None:
    """Monte Carlo sweeps: plan, run (locally or on a Dask cluster), report, replay one run."""


@contextlib.contextmanager
def _resumable(saved: Callable[[], str]) -> Iterator[None]:
    """Ctrl-C or SIGTERM inside: one line saying what ``saved()`` kept and how to resume, exit 130."""
    import signal

    from uasim.cli.main import _interruption

    def on_term(signum, frame):
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, on_term)
    try:
        yield
    except SystemExit:
        raise
    except BaseException as exc:  # bare, or wrapped by compiled code (see _interruption)
        if not isinstance(_interruption(exc), KeyboardInterrupt):
            raise
        click.echo(f"uasim: interrupted; {saved()}; run the same command again to resume", err=True)
        sys.exit(130)
    finally:
        signal.signal(signal.SIGTERM, previous)


def _print_plan(plan) -> None:
    spec = plan.spec
    click.echo(f"sweep          {spec.name} ({spec.design}, root_seed {spec.root_seed}, hold {spec.hold})")
    click.echo(f"design points  {len(plan.points)}")
    click.echo(f"replicates     {spec.replicates}")
    click.echo(f"runs           {len(plan.runs)}")
    for f in spec.factors:
        what = (", ".join(map(str, f.levels)) if f.levels is not None
                else f"range [{f.range[0]:g}, {f.range[1]:g}] ({f.scale})")
        click.echo(f"factor         {f.path}: {what}")


@sweep.command()
@click.argument("sweep_file", metavar="SWEEP.toml", type=click.Path(dir_okay=False))
def plan(sweep_file) -> None:
    """Check SWEEP.toml and print its design points and number of runs, without flying."""
    from uasim.sweep.design import build_plan
    from uasim.sweep.spec import load_sweep

    _print_plan(build_plan(load_sweep(sweep_file)))


def _run_options(what: str, quiet_help: str):
    """The options every command that flies on a cluster takes: -o, --workers, --scheduler, --quiet."""

    def add(command):
        for option in reversed((
            click.option("-o", "--output", "output", required=True, type=click.Path(file_okay=False),
                         help=f"{what.capitalize()} folder (created; an existing folder of the same {what} is resumed)."),
            click.option("--workers", type=int, default=None, help="Local worker processes [default: one per core]."),
            click.option("--scheduler", default=None, help="Address of an existing Dask scheduler (tcp://host:8786)."),
            click.option("--quiet", is_flag=True, help=quiet_help),
        )):
            command = option(command)
        return command

    return add


def _check_workers(workers: int | None) -> None:
    from uasim.errors import InputError

    if workers is not None and workers < 1:
        raise InputError(f"--workers must be >= 1, got {workers}")


@sweep.command()
@click.argument("sweep_file", metavar="SWEEP.toml", type=click.Path(dir_okay=False))
@_run_options("sweep", "No progress bar.")
def run(sweep_file, output, workers, scheduler, quiet) -> None:
    """Fly every run of SWEEP.toml through dask.distributed; results, plots and report.md in the folder."""
    from pathlib import Path

    from uasim.sweep.engine import run_sweep

    _check_workers(workers)
    bar = None
    state = {"done": 0, "total": 0, "ok": 0}

    def progress(done: int, total: int, successes: int) -> None:
        nonlocal bar
        state.update(done=done, total=total, ok=successes)
        if quiet:
            return
        if bar is None:
            bar = click.progressbar(length=total, label="flights", show_eta=True, show_pos=True,
                                    item_show_func=lambda _: f"{state['ok']}/{state['done']} completed",
                                    file=sys.stderr)
            bar.__enter__()
        bar.update(done - bar.pos)

    def saved() -> str:
        if bar is not None:
            bar.render_finish()
        return f"{state['done']} of {state['total']} runs are saved in {output}"

    try:
        with _resumable(saved):
            outcome = run_sweep(sweep_file, Path(output), workers=workers, scheduler=scheduler, progress=progress)
    finally:
        if bar is not None:
            bar.__exit__(None, None, None)
    flown = (f"{outcome.ran_now} flown now on {outcome.workers} workers" if outcome.ran_now
             else "all had finished before; nothing flown")
    click.echo(f"runs           {outcome.finished}/{outcome.planned} ({flown}, {outcome.wall_s:.0f} s)")
    click.echo(f"completed      {outcome.successes}; errors {outcome.errors}")
    click.echo(f"results        {Path(output) / 'results.parquet'} (results.csv)")
    click.echo(f"report         {Path(output) / 'report.md'}")


@sweep.command()
@click.argument("sweep_dir", metavar="DIR", type=click.Path(file_okay=False))
def report(sweep_dir) -> None:
    """Gather DIR's finished runs into results.parquet / results.csv and write report.md and its plots."""
    from pathlib import Path

    from uasim.sweep.engine import gather_results, read_sweep_meta
    from uasim.sweep.report import write_report

    folder = Path(sweep_dir)
    meta = read_sweep_meta(folder)
    results = gather_results(folder)
    write_report(results, meta, folder)
    click.echo(f"runs           {len(results)}/{meta.get('runs')}")
    click.echo(f"report         {folder / 'report.md'}")


@sweep.command()
@click.argument("sweep_dir", metavar="DIR", type=click.Path(file_okay=False))
@click.argument("run_id", type=int)
@click.option("-o", "--output", "output", required=True, type=click.Path(file_okay=False),
              help="Report folder of the flight (as 'uasim fly -o').")
@click.option("--quiet", is_flag=True, help="No progress on stderr.")
@click.option("--overwrite", is_flag=True, help="Also replace an output folder that uasim did not write.")
def replay(sweep_dir, run_id, output, quiet, overwrite) -> None:
    """Fly run RUN_ID of the sweep in DIR again and write its full flight report (map.png, ...)."""
    from pathlib import Path

    from uasim.pipeline import run_flight, write_flight_outputs
    from uasim.sweep.engine import planned_config

    from uasim.cli._progress import PhaseReporter
    from uasim.fileio import check_output_dir

    config = planned_config(Path(sweep_dir), run_id)
    check_output_dir(output, overwrite=overwrite)
    with PhaseReporter(enabled=not quiet) as phase:
        run_ = run_flight(config, phase=phase)
        write_flight_outputs(run_, output, overwrite=overwrite, phase=phase)
    click.echo(f"outcome        {run_.summary['outcome']}")
    click.echo(f"report         {Path(output) / 'summary.json'} (map.png, power.png, trajectory.csv)")


@sweep.command()
@click.argument("search_file", metavar="SEARCH.toml", type=click.Path(dir_okay=False))
@_run_options("search", "No line per batch.")
@click.option("--max-runs", "max_runs", type=int, default=None,
              help="The most flights of the search stage [default: the file's max_runs].")
def search(search_file, output, workers, scheduler, quiet, max_runs) -> None:
    """Find the candidate of SEARCH.toml with the least objective certified to meet its success target."""
    from pathlib import Path

    from uasim.errors import InputError
    from uasim.sweep.search import run_search

    _check_workers(workers)
    if max_runs is not None and max_runs < 1:
        raise InputError(f"--max-runs must be >= 1, got {max_runs}")
    def progress(e: dict) -> None:
        if quiet:
            return
        if e["stage"] == "rank":
            click.echo(f"ranking        {e['label']}: {e['objective']} {e['estimate']:.4g} over {e['runs']} flights",
                       err=True)
        else:
            what = "confirmation" if e["stage"] == "confirm" else "search"
            click.echo(f"{what:<13}  #{e['rank'] + 1} {e['label']}: {e['successes']}/{e['runs']} completed -> "
                       f"{e['status']} ({e['search_runs']} search flights)", err=True)

    with _resumable(lambda: f"every finished flight is saved in {output}"):
        out = run_search(search_file, Path(output), workers=workers, scheduler=scheduler, max_runs=max_runs,
                         progress=progress)
    s = out.summary
    click.echo(f"search         {s['name']}: {s['status']}")
    if s["winner"] is not None:
        objective = s["objective"]
        click.echo(f"winner         {s['winner']['label']} ({objective} {s['winner']['objective']:.4g})")
    cf = s["confirmation"]
    if cf is not None:
        pct = 100 * s["rule"]["confidence"]
        click.echo(f"confirmation   {cf['successes']}/{cf['runs']} completed on fresh forests; Clopper-Pearson {pct:g}% "
                   f"lower bound {100 * cf['clopper_pearson_lower']:.1f}% "
                   f"({'above' if cf['meets_target'] else 'not above'} the target {100 * s['rule']['target']:g}%)")
    fl = s["flights"]
    fixed = f"; fixed-sample design: {fl['fixed_n_design']}" if fl["fixed_n_design"] else ""
    click.echo(f"flights        {fl['search']} search + {fl['confirmation']} confirmation ({out.flown_now} flown now, "
               f"{out.wall_s:.0f} s){fixed}")
    click.echo(f"report         {Path(output) / 'search.md'} (search.json, sequential.png, candidates.png)")
