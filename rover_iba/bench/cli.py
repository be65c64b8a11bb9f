"""``rover-iba-bench``: the offline benchmark's command line, a thin layer over the bench modules.

Subcommands::

    run       every (world × algorithm × sensor layout × parameter point) episode in a process
              pool (--jobs) or on a Dask cluster (--cluster), written as results.json (+ a runs
              CSV, trajectory CSVs, figures and a markdown summary on request)
    plot      redraw the figures from a saved results.json and its trajectory CSVs
    report    regenerate docs/benchmarks.md from a results.json (rover_iba.bench.report)
    generate  write random world files (rover_iba.bench.generate)

Paths inside results.json (``trajectory_file``) are relative to the directory of that file.

Exit status: 0 success; 1 when some run raised inside its planner (recorded as outcome
``error``) or an output could not be written; 2 for bad usage or a bad config or world file,
reported on one line without a traceback.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, TextIO

import rover_iba
from rover_iba.bench.report import main_report, summary_markdown
from rover_iba.bench.suite import (
    SCHEMA_VERSION,
    OptimalPath,
    RunOutput,
    RunRecord,
    RunSpec,
    clean_json,
    execute,
    make_record,
    read_trajectory,
    summarise,
    trajectory_name,
    variant_name,
    write_runs_csv,
    write_trajectory,
)
from rover_iba.bench.sweep import ParamPoint, param_grid, param_types
from rover_iba.config import RoverConfig, SensorLayout, load_rover_config, load_sensor_layout
from rover_iba.errors import ConfigError, WorldError
from rover_iba.planners.base import PLANNER_NAMES
from rover_iba.world import World, load_world, load_worlds

PROG = "rover-iba-bench"


# ---------------------------------------------------------------------------- progress

class Progress:
    """A one-line progress bar on a terminal; silent (or one line per run) elsewhere."""

    def __init__(self, total: int, stream: TextIO, verbose: bool) -> None:
        self.total, self.stream, self.verbose = total, stream, verbose
        self.done = 0
        self.start = time.monotonic()
        self.bar = stream.isatty()

    def advance(self, line: str) -> None:
        self.done += 1
        if self.verbose:
            self._clear()
            print(f"[{self.done}/{self.total}] {line}", file=self.stream)
        self._draw()

    def _draw(self) -> None:
        if not self.bar:
            return
        elapsed = time.monotonic() - self.start
        frac = self.done / self.total if self.total else 1.0
        eta = elapsed / frac - elapsed if frac > 0 else 0.0
        width = 30
        filled = round(width * frac)
        text = (f"\r[{'#' * filled}{'.' * (width - filled)}] {self.done}/{self.total}"
                f" {elapsed:5.0f} s elapsed, ~{eta:.0f} s left")
        self.stream.write(text[: shutil.get_terminal_size().columns])
        self.stream.flush()

    def _clear(self) -> None:
        if self.bar:
            self.stream.write("\r" + " " * (shutil.get_terminal_size().columns - 1) + "\r")

    def close(self) -> None:
        if self.bar:
            self.stream.write("\n")
            self.stream.flush()


# ---------------------------------------------------------------------------- arguments

def _fraction(lo: float, hi: float) -> Callable[[str], float]:
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"expected {lo}..{hi}, got {text}")
        return value
    return parse


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected at least 1, got {value}")
    return value


def _positive_float(text: str) -> float:
    value = _fraction(1e-9, 1e9)(text)
    return value


def _build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=PROG, description="The rover-iba offline benchmark.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    run = sub.add_parser("run", help="run worlds × algorithms × sensor layouts",
                         description="Run every (world × algorithm × sensor layout) episode.")
    run.add_argument("--worlds", nargs="+", required=True, metavar="DIR_OR_FILE",
                     help="world files, or directories whose *.toml files are all worlds")
    run.add_argument("--algorithms", default="all",
                     help=f"comma-separated, from {','.join(PLANNER_NAMES)} (default: all)")
    run.add_argument("--vehicle", type=Path, default=Path("configs/rover.toml"),
                     help="rover config (default: configs/rover.toml)")
    run.add_argument("--sensors", help="comma-separated sensor layout files (default: the"
                     " vehicle config's layout)")
    run.add_argument("--noise", type=_fraction(0.0, 0.5), metavar="SIGMA_FRAC",
                     help="range noise, 1-sigma as a fraction of range (default: the layout's)")
    run.add_argument("--dropout", type=_fraction(0.0, 0.9), metavar="PROB",
                     help="probability that a reading is missing (default: the layout's)")
    run.add_argument("--seed", type=int, default=0, help="seed of every run's sensor noise")
    where = run.add_mutually_exclusive_group()
    where.add_argument("--jobs", type=_positive_int, default=None,
                       help="worker processes on this machine (default: the number of CPUs)")
    where.add_argument("--cluster", metavar="URL",
                       help="run on Dask distributed instead: a scheduler tcp://HOST:PORT, or"
                       " local:N for N local single-threaded workers (the 'cluster' extra)")
    run.add_argument("--param", action="append", default=[], metavar="NAME=V1,V2,...",
                     help="sweep a planner parameter over these values (repeatable: the grid is"
                     f" the product); NAME from {', '.join(sorted(param_types()))}")
    run.add_argument("--time-limit", type=_positive_float, metavar="S",
                     help="simulated seconds per run (default: scaled with the world)")
    run.add_argument("--json", type=Path, required=True, help="results file to write")
    run.add_argument("--csv", type=Path, metavar="FILE", help="the runs again, one CSV row each")
    run.add_argument("--trajectories", type=Path, metavar="DIR", help="one CSV per run")
    run.add_argument("--plots", type=Path, metavar="DIR", help="figures per world and layout")
    run.add_argument("--summary", metavar="FILE", help="markdown summary ('-' for stdout)")
    run.add_argument("--verbose", "-v", action="store_true", help="one line per finished run")

    plot = sub.add_parser("plot", help="redraw figures from a saved results.json",
                          description="Redraw the figures from results.json and trajectories.")
    plot.add_argument("--json", type=Path, required=True)
    plot.add_argument("--worlds", nargs="+", required=True, metavar="DIR_OR_FILE")
    plot.add_argument("--plots", type=Path, required=True, metavar="DIR")

    sub.add_parser("report", help="regenerate docs/benchmarks.md (see: report --help)",
                   add_help=False)
    sub.add_parser("generate", help="write random worlds (see: generate --help)", add_help=False)
    return parser


def parse_algorithms(text: str) -> list[str]:
    if text.strip() == "all":
        return list(PLANNER_NAMES)
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise ConfigError("--algorithms", "<list>", "expected at least one algorithm")
    for n in names:
        if n not in PLANNER_NAMES:
            raise ConfigError("--algorithms", n,
                              f"unknown algorithm (expected one of {', '.join(PLANNER_NAMES)})")
    if len(set(names)) != len(names):
        raise ConfigError("--algorithms", text, "expected each algorithm once")
    return names


def load_world_args(paths: Sequence[str]) -> list[World]:
    """Worlds from files and directories; names must be unique across all of them."""
    worlds: list[World] = []
    for text in paths:
        p = Path(text)
        if p.is_dir():
            found = load_worlds(p)
            if not found:
                raise WorldError(str(p), "<directory>", "expected at least one *.toml world")
            worlds += found
        elif p.exists():
            worlds.append(load_world(p))
        else:
            raise WorldError(str(p), "<path>", "no such world file or directory")
    seen: dict[str, str] = {}
    for w in worlds:
        if w.name in seen:
            raise WorldError(w.source, "name",
                             f"duplicate name {w.name!r} (also in {seen[w.name]})")
        seen[w.name] = w.source
    return worlds


def load_layouts(config: RoverConfig, sensors: str | None, noise: float | None,
                 dropout: float | None) -> list[SensorLayout]:
    layouts = ([load_sensor_layout(p.strip()) for p in sensors.split(",") if p.strip()]
               if sensors else [config.sensors])
    if not layouts:
        raise ConfigError("--sensors", "<list>", "expected at least one sensor layout file")
    names = [lay.name for lay in layouts]
    if len(set(names)) != len(names):
        raise ConfigError("--sensors", "name", f"expected distinct layout names, got {names}")
    return [lay.with_noise(lay.noise_sigma_frac if noise is None else noise,
                           lay.dropout_prob if dropout is None else dropout) for lay in layouts]


# ---------------------------------------------------------------------------- run

def _vehicle_meta(config: RoverConfig) -> dict[str, Any]:
    v, p = config.vehicle, config.planner
    return {"config": config.source, "radius_m": v.radius_m, "max_speed_mps": v.max_speed_mps,
            "max_yaw_rate_deg_s": math.degrees(v.max_yaw_rate_radps),
            "max_accel_mps2": v.max_accel_mps2, "max_decel_mps2": v.max_decel_mps2,
            "control_rate_hz": p.control_rate_hz,
            "goal_tolerance_m": p.goal_tolerance_m, "follow_margin_m": p.follow_margin_m,
            "min_margin_m": p.min_margin_m, "max_travel_factor": p.max_travel_factor}


class _Collector:
    """Parent-side bookkeeping while the pool works: files, figures and progress."""

    def __init__(self, args: argparse.Namespace, variants: Sequence[str],
                 progress: Progress) -> None:
        self.json_dir = Path(args.json).parent
        self.traj_dir: Path | None = args.trajectories
        self.plots_dir: Path | None = args.plots
        self.variants = list(variants)   # algorithm and sweep point, in the order of the specs
        self.progress = progress
        self.optimal: dict[str, OptimalPath] = {}
        self.outputs: dict[int, RunOutput] = {}
        self.traj_files: dict[int, str] = {}
        self.finished: dict[tuple[str, str], list[RunSpec]] = {}
        self.worlds: dict[str, World] = {}
        self.plotted: set[tuple[str, str]] = set()

    def on_optimal(self, opt: OptimalPath) -> None:
        self.optimal[opt.world] = opt
        length = "no path" if opt.length_m is None else f"{opt.length_m:.1f} m"
        self.progress.advance(f"shortest path of {opt.world}: {length}")
        for key in list(self.finished):
            if key[0] == opt.world:
                self._maybe_plot(key)

    def on_run(self, spec: RunSpec, out: RunOutput) -> None:
        self.outputs[spec.index] = out
        res = out.result
        world, sensors = spec.world.name, spec.config.sensors.name
        variant = variant_name(spec.algorithm, spec.params)
        if res is not None and self.traj_dir is not None:
            path = self.traj_dir / trajectory_name(world, spec.algorithm, sensors, spec.params)
            write_trajectory(path, res.trajectory)
            self.traj_files[spec.index] = Path(os.path.relpath(path, self.json_dir)).as_posix()
        if res is not None and self.plots_dir is None:
            self.outputs[spec.index] = replace(out, result=replace(res, trajectory=()))
        if res is None:
            line = f"{world} {variant} {sensors}: error: {out.error}"
        else:
            line = (f"{world} {variant} {sensors}: {res.outcome} after {res.time_s:.1f} s,"
                    f" {res.path_length_m:.1f} m ({res.wall_time_s:.1f} s wall)")
        self.progress.advance(line)
        key = (world, sensors)
        self.worlds[world] = spec.world
        self.finished.setdefault(key, []).append(spec)
        self._maybe_plot(key)

    def _maybe_plot(self, key: tuple[str, str]) -> None:
        world, sensors = key
        specs = self.finished[key]
        if (self.plots_dir is None or key in self.plotted or world not in self.optimal
                or len(specs) < len(self.variants)):
            return
        from rover_iba.bench.plots import Track

        order = {v: i for i, v in enumerate(self.variants)}
        tracks = []
        for spec in sorted(specs, key=lambda s: order[variant_name(s.algorithm, s.params)]):
            res = self.outputs[spec.index].result
            if res is not None:
                tracks.append(Track.from_rows(variant_name(spec.algorithm, spec.params),
                                              res.outcome, res.path_length_m,
                                              res.time_s, res.trajectory))
        _draw(self.plots_dir, self.worlds[world], sensors, tracks, self.optimal[world])
        self.plotted.add(key)
        # The trajectories are on disk (or not wanted): free them as the suite goes on.
        for spec in specs:
            out = self.outputs[spec.index]
            if out.result is not None:
                self.outputs[spec.index] = replace(out, result=replace(out.result, trajectory=()))


def _draw(plots_dir: Path, world: World, sensors: str, tracks: Sequence[Any],
          opt: OptimalPath) -> None:
    from rover_iba.bench.plots import (
        distance_figure_name,
        paths_figure_name,
        plot_distance,
        plot_paths,
    )

    plot_paths(plots_dir / paths_figure_name(world.name, sensors), world, sensors, tracks,
               opt.length_m, opt.points)
    plot_distance(plots_dir / distance_figure_name(world.name, sensors), world, sensors, tracks)


def _cmd_run(args: argparse.Namespace) -> int:
    algorithms = parse_algorithms(args.algorithms)
    worlds = load_world_args(args.worlds)
    config = load_rover_config(args.vehicle)
    layouts = load_layouts(config, args.sensors, args.noise, args.dropout)
    if args.plots is not None:
        from rover_iba.bench.plots import require_matplotlib

        require_matplotlib()
    grid: list[ParamPoint] = param_grid(args.param)
    cluster = None
    if args.cluster is not None:
        from rover_iba.bench.cluster import parse_cluster

        cluster = parse_cluster(args.cluster)
    record = args.trajectories is not None or args.plots is not None
    specs: list[RunSpec] = []
    for world in worlds:
        for layout in layouts:
            run_config = replace(config, sensors=layout)
            for algorithm in algorithms:
                for point in grid:
                    specs.append(RunSpec(len(specs), world, algorithm, run_config, args.seed,
                                         args.time_limit, record, dict(point)))
    jobs = min(args.jobs or os.cpu_count() or 1, len(specs) + len(worlds))
    progress = Progress(len(specs) + len(worlds), sys.stderr, args.verbose)
    variants = [variant_name(a, p) for a in algorithms for p in grid]
    collector = _Collector(args, variants, progress)

    def cluster_ready(threads: int, warning: str) -> None:
        nonlocal jobs
        jobs = threads
        if warning:
            print(f"{PROG}: warning: {warning}", file=sys.stderr)
        progress.start = time.monotonic()  # the bar's estimate should not count the start-up

    load_start = os.getloadavg()[0]
    started = time.monotonic()
    try:
        execute(specs, worlds, config.vehicle.radius_m, jobs, collector.on_optimal,
                collector.on_run, cluster, cluster_ready)
    finally:
        progress.close()
    elapsed = time.monotonic() - started

    records: list[RunRecord] = [
        make_record(s, collector.outputs[s.index], collector.optimal[s.world.name],
                    collector.traj_files.get(s.index)) for s in specs]
    groups = summarise(records)
    doc = {
        "schema": SCHEMA_VERSION,
        "meta": {
            "tool": PROG, "rover_iba_version": rover_iba.__version__,
            "created_utc": datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
            "vehicle": _vehicle_meta(config),
            "sensor_layouts": [{"name": lay.name, "beams": len(lay.beams),
                                "noise_sigma_frac": lay.noise_sigma_frac,
                                "dropout_prob": lay.dropout_prob} for lay in layouts],
            "algorithms": algorithms, "seed": args.seed, "time_limit_s": args.time_limit,
            "params": grid, "jobs": jobs, "cluster": args.cluster, "elapsed_s": elapsed,
            # Other work on the machine slows every timing figure: say how much there was.
            "load_average_1min": {"start": load_start, "end": os.getloadavg()[0]},
        },
        "worlds": [{"name": w.name, "source": w.source,
                    "reachable": (w.reachable if w.reachable is not None
                                  else collector.optimal[w.name].length_m is not None),
                    "reachable_from": "world file" if w.reachable is not None else "shortest path",
                    "straight_line_m": w.straight_line_m,
                    "optimal_length_m": collector.optimal[w.name].length_m,
                    "narrowest_gap_m": collector.optimal[w.name].narrowest_gap_m,
                    "optimal_path": [list(p) for p in collector.optimal[w.name].points]}
                   for w in worlds],
        "runs": [r.to_json() for r in records],
        "summary": {"runs": len(records), "worlds": len(worlds),
                    "wall_time_s": sum(r.wall_time_s or 0.0 for r in records),
                    "elapsed_s": elapsed, "groups": [g.to_json() for g in groups]},
    }
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(clean_json(doc), indent=1, allow_nan=False) + "\n",
                         encoding="utf-8")
    if args.csv is not None:
        write_runs_csv(args.csv, records)
    if args.summary:
        text = summary_markdown(records, groups)
        if args.summary == "-":
            sys.stdout.write(text)
        else:
            Path(args.summary).parent.mkdir(parents=True, exist_ok=True)
            Path(args.summary).write_text(text, encoding="utf-8")
    for w in worlds:
        found = collector.optimal[w.name].length_m is not None
        if w.reachable is not None and w.reachable != found:
            print(f"{PROG}: warning: {w.source} says reachable = {str(w.reachable).lower()},"
                  f" but the shortest-path search {'found' if found else 'found no'} path;"
                  " the file's value is used", file=sys.stderr)
    errors = [r for r in records if r.outcome == "error"]
    counts = ", ".join(f"{o} {n}" for o in ("reached", "unreachable", "collision", "timeout",
                                             "error")
                       if (n := sum(1 for r in records if r.outcome == o)))
    where = f"{jobs} jobs" if cluster is None else f"{jobs} worker threads on {args.cluster}"
    print(f"{PROG}: {len(records)} runs in {elapsed:.1f} s with {where} ({counts});"
          f" wrote {args.json}", file=sys.stderr)
    for r in errors:
        print(f"{PROG}: {r.world} {r.variant} {r.sensors}: {r.note}", file=sys.stderr)
    return 1 if errors else 0


# ---------------------------------------------------------------------------- plot

def _cmd_plot(args: argparse.Namespace) -> int:
    from rover_iba.bench.plots import Track, require_matplotlib
    from rover_iba.bench.report import load_results, records_of

    require_matplotlib()
    worlds = {w.name: w for w in load_world_args(args.worlds)}
    try:
        doc = load_results(args.json)
        records = records_of(doc)
    except (ValueError, KeyError, TypeError) as exc:
        raise ConfigError(str(args.json), "<results>", str(exc)) from exc
    optimal = {w["name"]: OptimalPath(w["name"], w["optimal_length_m"],
                                      tuple((p[0], p[1]) for p in w["optimal_path"]))
               for w in doc.get("worlds", [])}
    groups: dict[tuple[str, str], list[RunRecord]] = {}
    for r in records:
        groups.setdefault((r.world, r.sensors), []).append(r)
    drawn = 0
    for (world, sensors), rs in groups.items():
        if world not in worlds:
            print(f"{PROG}: skipping {world}: not among --worlds", file=sys.stderr)
            continue
        tracks = []
        for r in rs:
            if r.trajectory_file is None:
                continue
            try:
                rows = read_trajectory(args.json.parent / r.trajectory_file)
            except ValueError as exc:
                raise ConfigError(r.trajectory_file, "<csv>", str(exc)) from exc
            tracks.append(Track.from_rows(r.variant, r.outcome, r.path_length_m, r.time_s, rows))
        opt = optimal.get(world, OptimalPath(world, rs[0].optimal_length_m, ()))
        _draw(args.plots, worlds[world], sensors, tracks, opt)
        drawn += 1
    print(f"{PROG}: drew {2 * drawn} figures in {args.plots}", file=sys.stderr)
    return 0


# ---------------------------------------------------------------------------- entry point

def main(argv: list[str] | None = None) -> int:
    """Entry point of ``rover-iba-bench``; returns the exit status."""
    arguments = list(sys.argv[1:] if argv is None else argv)
    if arguments and arguments[0] == "generate":
        from rover_iba.bench.generate import main_generate

        return main_generate(arguments[1:])
    if arguments and arguments[0] == "report":
        return main_report(arguments[1:])
    parser = _build_parser()
    try:
        args = parser.parse_args(arguments)
    except SystemExit as exc:  # argparse has printed its usage message
        return exc.code if isinstance(exc.code, int) else 2
    try:
        if args.command == "run":
            return _cmd_run(args)
        return _cmd_plot(args)
    except ConfigError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # an output that cannot be written
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
