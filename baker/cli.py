"""The command line; exit codes; the only place that prints.

    baker run CONFIG.yaml [--only NAME ...] [--out DIR] [--quiet] [--verify]
                                        exit 0 all ok, 1 a job failed (or a budget was exceeded), 2 usage/config
    baker verify CONFIG.yaml [--only NAME ...] [--out DIR]    exit 0 within budgets, 1 a budget exceeded, 2 usage
    baker validate CONFIG.yaml                                     exit 0 valid, 2 invalid
    baker schema                                                   JSON Schema of the config
"""

import argparse
import json
import sys
import time
from pathlib import Path

from rich.console import Console
from rich.progress import BarColumn, Progress, SpinnerColumn, TextColumn, TimeElapsedColumn
from rich.table import Table

import baker
from baker.chart import parse_sweep, record_chart, sweep_job
from baker.config import config_schema, load_config
from baker.errors import BakerError, ConfigError
from baker.io.html import write_html_report
from baker.io.report import read_report
from baker.jobs import JOB_TYPES
from baker.pipeline import run_job_isolated

EXIT_OK, EXIT_JOB_FAILED, EXIT_USAGE = 0, 1, 2


def main(argv=None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return EXIT_USAGE
    return args.handler(args)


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
    run.set_defaults(handler=cmd_run)

    verify = commands.add_parser("verify", help="check outputs already on disk against the config's budgets")
    verify.add_argument("config", type=Path, help="YAML config file")
    verify.add_argument("--only", nargs="+", metavar="NAME", help="verify only these jobs")
    verify.add_argument("--out", type=Path, help="output folder (overrides the config's output:)")
    verify.add_argument("--quiet", action="store_true", help="print only the tables, summary and errors")
    verify.set_defaults(handler=cmd_verify)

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
    return parser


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
    try:
        base_dir, jobs, output = _select(args, console)
        _check_inputs_exist(jobs, base_dir, args.config)
    except BakerError as exc:
        return _usage_error(console, exc)
    started = time.perf_counter()
    reports = _run_tasks("bake", jobs, base_dir, output, console, args.quiet)
    verified = _run_tasks("verify", [j for j in jobs if reports[j.name].get("status") == "ok"], base_dir, output,
                          console, args.quiet) if args.verify else {}
    return _finish(jobs, reports, verified, output, console, started)


def cmd_verify(args) -> int:
    console = Console(stderr=True, soft_wrap=True)
    try:
        base_dir, jobs, output = _select(args, console)
    except BakerError as exc:
        return _usage_error(console, exc)
    started = time.perf_counter()
    verified = _run_tasks("verify", jobs, base_dir, output, console, args.quiet)
    reports = {job.name: _read_report(output / job.name) for job in jobs}
    return _finish(jobs, reports, verified, output, console, started)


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


def _run_tasks(task, jobs, base_dir, output, console, quiet):
    """Bake or verify each job in its own process, with progress; returns {job name: result}."""
    results = {}
    with Progress(SpinnerColumn(), TextColumn("{task.description}"), BarColumn(), TextColumn("{task.fields[note]}"),
                  TimeElapsedColumn(), console=console, disable=quiet, transient=True) as progress:
        for number, job in enumerate(jobs, 1):
            label = f"[{number}/{len(jobs)}] {job.name}"
            bar = progress.add_task(label, total=None, note="")

            def on_event(kind, *fields, bar=bar, label=label, job=job):
                if kind == "stage":
                    progress.update(bar, description=f"{label}: {fields[0]}", total=None, completed=0, note="")
                elif kind == "progress":
                    progress.update(bar, total=fields[2], completed=fields[1], note=f"{fields[1]}/{fields[2]}")
                elif kind == "warning":
                    progress.console.print(f"  [yellow]warning[/] {job.name}: {fields[0]}", highlight=False)

            result = run_job_isolated(job, base_dir=base_dir, out_dir=output / job.name, on_event=on_event, task=task)
            progress.remove_task(bar)
            results[job.name] = result
            if task == "bake":
                if result["status"] == "ok":
                    if not quiet:
                        seconds = sum(result["timings_s"].values())
                        console.print(f"[green]ok[/]     {job.name}  ({seconds:.2f} s) -> {output / job.name}", highlight=False)
                else:
                    console.print(f"[red]FAILED[/] {job.name}: {result['error']}", highlight=False)
            else:
                _print_checks(console, job.name, result)
    return results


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


def _finish(jobs, reports, verified, output, console, started) -> int:
    """Summary, report.html, exit code."""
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
    write_html_report(output, entries)
    elapsed = time.perf_counter() - started
    console.print(f"\n{len(jobs) - len(failed)} of {len(jobs)} jobs succeeded in {elapsed:.1f} s; "
                  f"outputs in {output} (report.html)", highlight=False)
    for name, error in failed:
        console.print(f"  [red]failed[/] {name}: {error}", highlight=False)
    return EXIT_JOB_FAILED if failed else EXIT_OK


def _check_inputs_exist(jobs, base_dir, config_path):
    """Missing input files are config errors (exit 2, nothing runs); loading problems fail the job."""
    missing = [f"{config_path}: {job.name}.{key}: {base_dir / relative}: file not found"
               for job in jobs for key, relative in job.input_files().items() if not (base_dir / relative).is_file()]
    if missing:
        raise ConfigError("\n".join(missing))


if __name__ == "__main__":
    sys.exit(main())
