"""The command line; exit codes; the only place that prints.

    baker run CONFIG.yaml [--only NAME ...] [--out DIR] [--quiet]   exit 0 all ok, 1 a job failed, 2 usage/config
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

import baker
from baker.config import config_schema, load_config
from baker.errors import BakerError, ConfigError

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
    run.set_defaults(handler=cmd_run)

    validate = commands.add_parser("validate", help="check a config and that its input files exist and load")
    validate.add_argument("config", type=Path)
    validate.set_defaults(handler=cmd_validate)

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
    """Every input file exists and loads (meshes through the same loader the bake uses)."""
    from baker.io.mesh import load_mesh

    problems = []
    for index, job in enumerate(config.jobs):
        for key, relative in job.input_files().items():
            path = base_dir / relative
            try:
                if not path.is_file():
                    raise BakerError(f"{path}: file not found")
                if key in ("low", "high"):
                    load_mesh(path)
            except BakerError as exc:
                problems.append(f"{config_path}: jobs[{index}].{key}: {exc}")
    if problems:
        raise ConfigError("\n".join(problems))


def cmd_run(args) -> int:
    from baker.pipeline import run_job_isolated

    console = Console(stderr=True, soft_wrap=True)
    try:
        config, base_dir = load_config(args.config)
        jobs = config.jobs
        if args.only:
            unknown = sorted(set(args.only) - {job.name for job in jobs})
            if unknown:
                raise ConfigError(f"--only: no job named {', '.join(unknown)} in {args.config} "
                                  f"(jobs: {', '.join(job.name for job in jobs)})")
            jobs = [job for job in jobs if job.name in args.only]
        _check_inputs_exist(jobs, base_dir, args.config)
    except BakerError as exc:
        return _usage_error(console, exc)
    output = args.out.resolve() if args.out else base_dir / config.output

    failed, started = [], time.perf_counter()
    with Progress(SpinnerColumn(), TextColumn("{task.description}"), BarColumn(), TextColumn("{task.fields[note]}"),
                  TimeElapsedColumn(), console=console, disable=args.quiet, transient=True) as progress:
        for number, job in enumerate(jobs, 1):
            label = f"[{number}/{len(jobs)}] {job.name}"
            task = progress.add_task(label, total=None, note="")

            def on_event(kind, *fields, task=task, label=label):
                if kind == "stage":
                    progress.update(task, description=f"{label}: {fields[0]}", total=None, completed=0, note="")
                elif kind == "progress":
                    progress.update(task, total=fields[2], completed=fields[1], note=f"{fields[1]}/{fields[2]}")
                elif kind == "warning":
                    progress.console.print(f"  [yellow]warning[/] {job.name}: {fields[0]}", highlight=False)

            report = run_job_isolated(job, base_dir=base_dir, out_dir=output / job.name, on_event=on_event)
            progress.remove_task(task)
            if report["status"] == "ok":
                if not args.quiet:
                    total = sum(report["timings_s"].values())
                    console.print(f"[green]ok[/]     {job.name}  ({total:.2f} s) -> {output / job.name}", highlight=False)
            else:
                failed.append((job.name, report["error"]))
                console.print(f"[red]FAILED[/] {job.name}: {report['error']}", highlight=False)

    elapsed = time.perf_counter() - started
    console.print(f"\n{len(jobs) - len(failed)} of {len(jobs)} jobs succeeded in {elapsed:.1f} s; outputs in {output}",
                  highlight=False)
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
