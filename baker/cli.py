"""The command line; exit codes; the only place that prints.

    baker run CONFIG.yaml [--only NAME ...] [--out DIR] [--quiet] [--verify] [--jobs N] [--threads T]
              [--timeout S] [--force] [--shard K/N] [--executor local|dask --scheduler ADDRESS]
                                        exit 0 all ok, 1 a job failed (or a budget was exceeded), 2 usage/config,
                                        130 stopped by Ctrl-C
    baker verify CONFIG.yaml [--only NAME ...] [--out DIR] [--jobs N]
                                        exit 0 within budgets, 1 a budget exceeded, 2 usage
    baker validate CONFIG.yaml                                     exit 0 valid, 2 invalid
    baker schema                                                   JSON Schema of the config
    baker view OUTDIR [--job NAME] [--print]                       open report.html (its 3D viewers);
                                        exit 0 opened, 1 no browser, 2 no report (or no such viewer)
"""

import argparse
import json
import os
import signal
import sys
import time
from pathlib import Path

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    SpinnerColumn,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.table import Table

import baker
from baker.batch import (
    WARM_UP,
    DaskExecutor,
    Interrupted,
    LocalPool,
    parse_shard,
    shard_jobs,
    threads_per_worker,
)
from baker.chart import parse_sweep, record_chart, sweep_job
from baker.config import config_schema, load_config
from baker.errors import BakerError, ConfigError
from baker.io.html import write_html_report
from baker.io.report import read_report
from baker.isolate import ForkServer
from baker.jobs import JOB_TYPES
from baker.parallel import THREADS_VARIABLE, cores
from baker.pipeline import up_to_date

EXIT_OK, EXIT_JOB_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130


def main(argv=None, *, started=()) -> int:
    """Run a command; ``started``: the fork server already started for ``baker run`` (baker.__main__),
    adopted by its pool or stopped."""
    try:
        parser = _parser()
        args = parser.parse_args(argv)
        if args.command is None:
            parser.print_help()
            return EXIT_USAGE
        args.started = list(started)
        return args.handler(args)
    finally:
        for server in started:  # not adopted (another command, a usage error, nothing to run): no waiting
            server.kill()


def _parser():
    parser = argparse.ArgumentParser(prog="baker", description="Headless, reproducible asset baking from a YAML config.")
    parser.add_argument("--version", action="version", version=f"baker {baker.__version__}")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND")

    run = commands.add_parser("run", help="run the jobs of a config")
    run.add_argument("config", type=Path, help="YAML config file")
    run.add_argument("--only", nargs="+", metavar="NAME", help="run only these jobs")
    run.add_argument("--out", type=Path, help="output folder (overrides the config's output:)")
    run.add_argument("--quiet", action="store_true", help="print only the summary and errors")
    run.add_argument("--verify", action="store_true", help="verify each successful job against its budgets")
    run.add_argument("--jobs", type=_positive, default=cores(), metavar="N",
                     help="jobs at once, each in a long-lived worker process (default: one per core)")
    run.add_argument("--threads", type=_positive, metavar="T",
                     help="ray/tile threads per job (default: cores / workers, or BAKER_THREADS where set)")
    run.add_argument("--timeout", type=float, default=0, metavar="S",
                     help="seconds a job may take before it is stopped and failed (default 0: no limit)")
    run.add_argument("--force", action="store_true", help="re-bake jobs that are up to date")
    run.add_argument("--shard", metavar="K/N",
                     help="run only the jobs whose index in the config is K modulo N (K 0-based)")
    run.add_argument("--executor", choices=("local", "dask"), default="local",
                     help="local worker processes (default), or a Dask distributed cluster (needs --scheduler)")
    run.add_argument("--scheduler", metavar="ADDRESS", help="the Dask scheduler, e.g. tcp://10.0.0.5:8786")
    run.set_defaults(handler=cmd_run)

    verify = commands.add_parser("verify", help="check outputs already on disk against the config's budgets")
    verify.add_argument("config", type=Path, help="YAML config file")
    verify.add_argument("--only", nargs="+", metavar="NAME", help="verify only these jobs")
    verify.add_argument("--out", type=Path, help="output folder (overrides the config's output:)")
    verify.add_argument("--quiet", action="store_true", help="print only the tables, summary and errors")
    verify.add_argument("--jobs", type=_positive, default=cores(), metavar="N",
                        help="jobs verified at once (default: one per core)")
    verify.set_defaults(handler=cmd_verify, threads=None, timeout=0, executor="local", shard=None)

    validate = commands.add_parser("validate", help="check a config and that its input files exist and load")
    validate.add_argument("config", type=Path)
    validate.set_defaults(handler=cmd_validate)

    chart = commands.add_parser("chart", help="re-bake a job over a range of one option; chart time vs error")
    chart.add_argument("config", type=Path, help="YAML config file")
    chart.add_argument("--job", required=True, metavar="NAME", help="the job to sweep")
    chart.add_argument("--sweep", required=True, metavar="KEY=V1,V2,...",
                       help="dotted option and values, the last = the reference, e.g. supersample=1,2,4,8")
    chart.add_argument("--out", type=Path, help="output folder (overrides the config's output:)")
    chart.add_argument("--quiet", action="store_true")
    chart.set_defaults(handler=cmd_chart)

    schema = commands.add_parser("schema", help="print the JSON Schema of the config")
    schema.set_defaults(handler=cmd_schema)

    view = commands.add_parser("view", help="open an output folder's report.html, with its 3D viewers, in a web browser")
    view.add_argument("outdir", type=Path, help="the output folder (the config's output:, or --out)")
    view.add_argument("--job", metavar="NAME", help="open this job's 3D viewer")
    view.add_argument("--print", dest="print_only", action="store_true",
                      help="print the report's file:// URL instead of opening it")
    view.set_defaults(handler=cmd_view)
    return parser


def _positive(text):
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text}: must be 1 or more")
    return value


def _usage_error(console, message) -> int:
    console.print(f"[bold red]error:[/] {message}", markup=True, highlight=False)
    return EXIT_USAGE


def cmd_schema(args) -> int:
    print(json.dumps(config_schema(), indent=2))
    return EXIT_OK


def cmd_validate(args) -> int:
    console = Console(stderr=True, soft_wrap=True)
    try:
        config, base_dir = load_config(args.config)
        _check_inputs(config, base_dir, args.config)
    except BakerError as exc:
        return _usage_error(console, exc)
    Console().print(f"{args.config}: valid ({len(config.jobs)} jobs)", highlight=False)
    return EXIT_OK


def _check_inputs(config, base_dir, config_path):
    """Every input file exists and loads (through the loaders the job type's stages use)."""
    problems = []
    for index, job in enumerate(config.jobs):
        for key, relative in job.input_files().items():
            path = base_dir / relative
            try:
                if not path.is_file():
                    raise BakerError(f"{path}: file not found")
                JOB_TYPES[job.type].check_input(key, path)
            except BakerError as exc:
                problems.append(f"{config_path}: jobs[{index}].{key}: {exc}")
    if problems:
        raise ConfigError("\n".join(problems))


def _select(args, console):
    """Config, base folder, the jobs --only picks, and the output folder; ConfigError on bad input."""
    config, base_dir = load_config(args.config)
    jobs = config.jobs
    if getattr(args, "shard", None):
        jobs = shard_jobs(jobs, *parse_shard(args.shard))
    if args.only:
        unknown = sorted(set(args.only) - {job.name for job in jobs})
        if unknown:
            raise ConfigError(f"--only: no job named {', '.join(unknown)} in {args.config} "
                              f"(jobs: {', '.join(job.name for job in jobs)})")
        jobs = [job for job in jobs if job.name in args.only]
    output = args.out.resolve() if args.out else base_dir / config.output
    return base_dir, jobs, output


def cmd_run(args) -> int:
    console = Console(stderr=True, soft_wrap=True)
    # the workers' fork server starts now (or has started, see baker.__main__): its imports overlap
    # the config load and the input checks
    early = args.started or [ForkServer(warm=WARM_UP)]
    if args.executor != "local":
        early = []
    try:
        return _run(args, console, early)
    finally:
        for server in early + args.started:  # not needed after all (nothing to run, a usage error): no waiting
            server.kill()


def _run(args, console, early) -> int:
    try:
        base_dir, jobs, output = _select(args, console)
        _check_inputs_exist(jobs, base_dir, args.config)
        if args.executor == "dask" and not args.scheduler:
            raise ConfigError("--executor dask needs --scheduler ADDRESS (e.g. tcp://10.0.0.5:8786)")
        if args.scheduler and args.executor != "dask":
            raise ConfigError("--scheduler is for --executor dask")
    except BakerError as exc:
        return _usage_error(console, exc)
    started = time.perf_counter()
    reports, skipped, times = {}, set(), {}
    if not args.force:  # incremental: a job whose inputs, config and baker version match its last report
        for job in jobs:
            report = up_to_date(job, base_dir=base_dir, out_dir=output / job.name)
            if report is not None:
                reports[job.name] = report
                skipped.add(job.name)
                if not args.quiet:
                    console.print(f"[dim]up-to-date[/] {job.name}", highlight=False)
    todo = [job for job in jobs if job.name not in skipped]
    to_verify = [job for job in jobs if job.name in skipped and "verify" not in reports[job.name]]
    try:
        tasks = max(len(todo), len(to_verify) if args.verify else 0)
        executor = _executor(args, tasks, early if tasks else ())
    except BakerError as exc:
        return _usage_error(console, exc)
    verified = {job.name: reports[job.name]["verify"] for job in jobs if job.name in skipped and args.verify
                and "verify" in reports[job.name]}
    signal.signal(signal.SIGTERM, signal.default_int_handler)  # a farm's or CI's stop: as Ctrl-C
    task = "bake"
    try:
        reports.update(_run_tasks(executor, "bake", todo, base_dir, output, console, args.quiet, times))
        if args.verify:
            task = "verify"
            ok = [job for job in todo if reports[job.name].get("status") == "ok"] + to_verify
            verified.update(_run_tasks(executor, "verify", ok, base_dir, output, console, args.quiet, times))
    except Interrupted as stop:
        if task == "bake":
            reports.update(stop.results)
        return _interrupted(jobs, reports, skipped, stop, output, console, started, args, task)
    finally:
        executor.close()
    return _finish(jobs, reports, verified, output, console, started, times=times, skipped=skipped,
                   html=_html_name(args))


def cmd_verify(args) -> int:
    console = Console(stderr=True, soft_wrap=True)
    try:
        base_dir, jobs, output = _select(args, console)
    except BakerError as exc:
        return _usage_error(console, exc)
    started = time.perf_counter()
    executor, times = _executor(args, len(jobs)), {}
    try:
        verified = _run_tasks(executor, "verify", jobs, base_dir, output, console, args.quiet, times)
    except Interrupted:
        console.print("\nstopped (Ctrl-C)", highlight=False)
        return EXIT_INTERRUPTED
    finally:
        executor.close()
    reports = {job.name: _read_report(output / job.name) for job in jobs}
    return _finish(jobs, reports, verified, output, console, started, times=times)


def cmd_view(args) -> int:
    import webbrowser
    from urllib.parse import quote

    from baker.io.viewer import DATA_FILE

    console = Console(stderr=True, soft_wrap=True)
    report = args.outdir / "report.html"
    if not report.is_file():
        return _usage_error(console, f"{report}: no report.html (baker run writes it into the output folder)")
    url = report.resolve().as_uri()
    if args.job is not None:
        if not (args.outdir / args.job / DATA_FILE).is_file():
            return _usage_error(console, f"{args.outdir / args.job}: no 3D viewer data ({DATA_FILE}): "
                                         "not a job of this report, or it has no mesh to show")
        url += f"#view={quote(args.job)}"
    print(url)
    if args.print_only:
        return EXIT_OK
    if not webbrowser.open(url):
        console.print("no web browser could be started; open the URL above", highlight=False)
        return EXIT_JOB_FAILED
    return EXIT_OK


def _executor(args, tasks, started=()):
    """The local pool (workers = min(--jobs, tasks), threads each = --threads, else BAKER_THREADS,
    else cores / workers; ``started``: the fork server already started, adopted), or a Dask client."""
    if args.executor == "dask":
        return DaskExecutor(args.scheduler, timeout_s=args.timeout)
    workers = max(1, min(args.jobs, tasks))
    threads = args.threads or int(os.environ.get(THREADS_VARIABLE) or 0) or threads_per_worker(workers)
    return LocalPool(workers, threads=threads, timeout_s=args.timeout, server=started[0] if started else None)


def _html_name(args):
    """report.html; a shard writes its own (report-shard-K-of-N.html), so shards do not overwrite each other's."""
    if getattr(args, "shard", None):
        k, n = parse_shard(args.shard)
        return f"report-shard-{k}-of-{n}.html"
    return "report.html"


def cmd_chart(args) -> int:
    console = Console(stderr=True, soft_wrap=True)
    try:
        args.only = [args.job]
        base_dir, jobs, output = _select(args, console)
        _check_inputs_exist(jobs, base_dir, args.config)
        key, values = parse_sweep(args.sweep)
        job = jobs[0]
        with Progress(SpinnerColumn(), TextColumn("{task.description}"), TimeElapsedColumn(), console=console,
                      disable=args.quiet, transient=True) as progress:
            bar = progress.add_task(f"sweep {args.sweep}", total=None)
            chart = sweep_job(job, key, values, base_dir=base_dir, out_dir=output / job.name,
                              on_event=lambda kind, *f: kind == "stage" and progress.update(bar, description=f"sweep {args.sweep}: {f[0]}"))
    except BakerError as exc:
        return _usage_error(console, exc)
    table = Table(title=f"{job.name}: {chart['key']} (reference {chart['key']}={chart['reference']})", title_justify="left")
    table.add_column(chart["key"])
    table.add_column("bake s")
    for name in chart["errors"]:
        table.add_column(f"{name} {chart['error_units'][name]}")
    for i, value in enumerate(chart["values"]):
        table.add_row(str(value), f"{chart['seconds'][i]:.2f}", *(f"{chart['errors'][n][i]:.4g}" for n in chart["errors"]))
    console.print(table)
    report = output / job.name / "report.json"
    if report.is_file():
        record_chart(report, chart)
    console.print(f"chart: {output / job.name / chart['png']}", highlight=False)
    return EXIT_OK


def _run_tasks(executor, task, jobs, base_dir, output, console, quiet, times):
    """Bake or verify each job on the executor, with one progress bar for the batch and a line per
    finished job; returns {job name: result} and adds each job's wall time to ``times``."""
    if not jobs:
        return {}
    running = {}  # job name -> what it is doing, for the bar's description

    def describe():
        doing = ", ".join(f"{name} ({what})" if what else name for name, what in running.items())
        return f"{task} {doing}" if doing else task

    with Progress(SpinnerColumn(), TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                  TimeElapsedColumn(), TextColumn("eta"), TimeRemainingColumn(), console=console, disable=quiet,
                  transient=True) as progress:
        bar = progress.add_task(task, total=len(jobs))

        def on_event(job, kind, *fields):
            if kind == "stage":
                running[job.name] = fields[0]
            elif kind == "progress":
                running[job.name] = f"{fields[0]} {fields[1]}/{fields[2]}"
            elif kind == "warning":
                progress.console.print(f"  [yellow]warning[/] {job.name}: {fields[0]}", highlight=False)
            progress.update(bar, description=describe())

        def on_done(job, result, seconds):
            running.pop(job.name, None)
            progress.update(bar, advance=1, description=describe())
            times[job.name] = times.get(job.name, 0.0) + seconds
            if task == "bake":
                if result["status"] == "ok":
                    if not quiet:
                        progress.console.print(f"[green]ok[/]     {job.name}  ({seconds:.2f} s) -> {output / job.name}",
                                               highlight=False)
                else:
                    progress.console.print(f"[red]FAILED[/] {job.name}: {result['error']}", highlight=False)
            else:
                _print_checks(progress.console, job.name, result)

        return executor.run(task, jobs, base_dir, output, on_event=on_event, on_done=on_done)


def _print_checks(console, name, result):
    if result.get("status") == "failed":  # the verify process itself failed (crash, internal error)
        console.print(f"[red]FAILED[/] verify {name}: {result['error']}", highlight=False)
        return
    table = Table(title=f"verify {name}: {'[green]pass[/]' if result['passed'] else '[red]FAIL[/]'}", title_justify="left")
    for column in ("map", "metric", "value", "budget", ""):
        table.add_column(column)
    for check in result["checks"]:
        table.add_row(check["map"], check["metric"], f"{check['value']:.4g}", f"<= {check['budget']:.4g}",
                      "[green]pass[/]" if check["passed"] else "[red]FAIL[/]")
    console.print(table)
    for error in result["errors"]:
        console.print(f"  [red]error[/] {name}: {error}", highlight=False)


def _read_report(job_dir):
    try:
        return read_report(job_dir / "report.json")
    except (OSError, ValueError):
        return {"status": "failed", "error": f"{job_dir / 'report.json'}: no readable bake report"}


def _finish(jobs, reports, verified, output, console, started, *, times, skipped=(), html="report.html") -> int:
    """Summary (every job with its status and time), report.html, exit code."""
    failed = []
    for job in jobs:
        report, check = reports.get(job.name, {}), verified.get(job.name)
        if report.get("status") != "ok":
            failed.append((job.name, report.get("error", "not run")))
        elif check is not None and check.get("status") == "failed":
            failed.append((job.name, f"verify: {check['error']}"))
        elif check is not None and not check["passed"]:
            over = [f"{c['map']}.{c['metric']} {c['value']:.3g} > {c['budget']:.3g}" for c in check["checks"] if not c["passed"]]
            failed.append((job.name, "verify: " + "; ".join(over + check["errors"])))
    entries = [{"job": job.name, "report": reports.get(job.name, {}),
                "verify": verified.get(job.name) if verified.get(job.name, {}).get("status") != "failed" else None}
               for job in jobs]
    output.mkdir(parents=True, exist_ok=True)
    write_html_report(output, entries, name=html)
    elapsed = time.perf_counter() - started
    up = f" ({len(skipped)} up-to-date)" if skipped else ""
    console.print(f"\n{len(jobs) - len(failed)} of {len(jobs)} jobs succeeded{up} in {elapsed:.1f} s; "
                  f"outputs in {output} ({html})", highlight=False)
    errors = dict(failed)
    for job in jobs:
        time_s = f"{times[job.name]:7.2f} s" if job.name in times else " " * 9
        if job.name in errors:
            console.print(f"  {time_s}  [red]failed[/] {job.name}: {errors[job.name]}", highlight=False)
        else:
            console.print(f"  {time_s}  {'up-to-date' if job.name in skipped else '[green]ok[/]'} {job.name}",
                          highlight=False)
    return EXIT_JOB_FAILED if failed else EXIT_OK


def _interrupted(jobs, reports, skipped, stop, output, console, started, args, task) -> int:
    """Ctrl-C (or SIGTERM): the summary says what finished, what was stopped and what was not run
    (baked or, during --verify, verified); report.html covers the jobs whose bake finished."""
    done = [job for job in jobs if job.name in reports]
    if done:
        output.mkdir(parents=True, exist_ok=True)
        write_html_report(output, [{"job": job.name, "report": reports[job.name], "verify": None} for job in done],
                          name=_html_name(args))
    ok = sum(reports[job.name].get("status") == "ok" for job in done)
    console.print(f"\nstopped (Ctrl-C or SIGTERM) after {time.perf_counter() - started:.1f} s: "
                  f"{ok} of {len(jobs)} jobs succeeded{f' ({len(skipped)} up-to-date)' if skipped else ''}",
                  highlight=False)
    for job in done:
        if reports[job.name].get("status") != "ok":
            console.print(f"  [red]failed[/] {job.name}: {reports[job.name].get('error')}", highlight=False)
    what = "" if task == "bake" else " (its verify)"
    for name in stop.cancelled:
        console.print(f"  [yellow]cancelled[/] {name}{what}: stopped while running; nothing of it was kept",
                      highlight=False)
    for name in stop.not_run:
        console.print(f"  [yellow]not run[/] {name}{what}", highlight=False)
    return EXIT_INTERRUPTED


def _check_inputs_exist(jobs, base_dir, config_path):
    """Missing input files are config errors (exit 2, nothing runs); loading problems fail the job."""
    missing = [f"{config_path}: {job.name}.{key}: {base_dir / relative}: file not found"
               for job in jobs for key, relative in job.input_files().items() if not (base_dir / relative).is_file()]
    if missing:
        raise ConfigError("\n".join(missing))


if __name__ == "__main__":
    sys.exit(main())
