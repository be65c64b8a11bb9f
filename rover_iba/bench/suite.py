"""A benchmark suite: every (world × algorithm × sensor layout) episode, its records and summary.

This module owns the data of a benchmark, not its presentation: the run specifications, the
worker functions a process pool executes (one :func:`run_episode` or one shortest-path
reference per task), the JSON records built from the results, the per-(algorithm, sensors)
summary and the trajectory CSV files. The command line (:mod:`rover_iba.bench.cli`), the plots
(:mod:`rover_iba.bench.plots`) and the markdown reports (:mod:`rover_iba.bench.report`) build on
it.

Metric definitions (also stated in docs/benchmarks.md):

* *path ratio* — travelled length over the length of the shortest collision-free path for the
  disc robot (:func:`rover_iba.bench.optimal.shortest_path`), over reached runs only.
* *success rate* — reached runs over runs on worlds whose goal is reachable.
* *correct-unreachable rate* — runs that reported ``unreachable`` over runs on worlds whose goal
  is unreachable.
* *speed factor* — simulated seconds per wall-clock second of one core (each run uses one core).
* *clearance* — body to the nearest solid, sampled once per control step
  (:mod:`rover_iba.bench.runner`): per run its minimum, 5th percentile and median over the steps;
  per group the smallest minimum of any run and the medians over runs of the runs' 5th
  percentiles and medians (the typical run's, not a pool of every step of every run, in which
  the longest runs would outweigh the rest).

A run may carry a sweep point (``params``, :mod:`rover_iba.bench.sweep`): the planner
parameters it overrides. Groups are (algorithm, sensors, sweep point); ``variant`` names an
algorithm and its point together, ``iba[follow_margin_m=0.3]``, and is plain ``iba`` without one.
"""

from __future__ import annotations

import csv
import math
import statistics
import traceback
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from dataclasses import MISSING, asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Self

from rover_iba.bench.runner import TRAJECTORY_HEADER, EpisodeResult, TrajectoryRow, run_episode
from rover_iba.bench.sweep import ParamPoint, point_label, point_slug
from rover_iba.config import RoverConfig
from rover_iba.world import World

if TYPE_CHECKING:
    from rover_iba.bench.cluster import ClusterAddress

OUTCOMES: tuple[str, ...] = ("reached", "unreachable", "collision", "timeout", "error")
"""``error`` marks a run whose planner raised; its note carries the exception."""

SCHEMA_VERSION = 2
"""2 added the clearance percentiles and sweep points (``params``); files of version 1 still load."""

_OLD_TRAJECTORY_HEADER = TRAJECTORY_HEADER[:-1]  # before the clearance column


# ---------------------------------------------------------------------------- tasks

@dataclass(frozen=True)
class RunSpec:
    """One episode to run; ``index`` fixes its place in the results whatever the finish order."""

    index: int
    world: World
    algorithm: str
    config: RoverConfig
    seed: int
    time_limit_s: float | None
    record: bool
    params: ParamPoint = field(default_factory=dict)


@dataclass(frozen=True)
class RunOutput:
    """What a worker sends back: the episode, or the error that stopped it."""

    spec_index: int
    result: EpisodeResult | None
    error: str = ""


@dataclass(frozen=True)
class OptimalPath:
    """The reference shortest path of one world for the benchmark's vehicle radius."""

    world: str
    length_m: float | None                  # None: no collision-free path exists
    points: tuple[tuple[float, float], ...]  # (x_m, y_m) vertices, start to goal
    narrowest_gap_m: float | None = None     # the narrowest gap the body fits (None: no gap)


def execute_run(spec: RunSpec) -> RunOutput:
    """Worker entry point: one episode; a planner exception becomes an ``error`` output."""
    try:
        result = run_episode(spec.world, spec.algorithm, spec.config, seed=spec.seed,
                             time_limit_s=spec.time_limit_s, record=spec.record,
                             params=spec.params)
    except Exception as exc:  # a broken planner must not take the whole suite down with it
        last = traceback.format_exception_only(type(exc), exc)[-1].strip()
        return RunOutput(spec.index, None, last)
    return RunOutput(spec.index, result)


def compute_optimal(world: World, radius_m: float) -> OptimalPath:
    """Worker entry point: the shortest-path reference for one world."""
    from rover_iba.bench.gaps import narrowest_gap_m
    from rover_iba.bench.optimal import shortest_path  # heavy; only the workers need it

    gap = narrowest_gap_m(world, 2.0 * radius_m)
    gap_m = gap if math.isfinite(gap) else None
    found = shortest_path(world, radius_m)
    if found is None:
        return OptimalPath(world.name, None, (), gap_m)
    length, points = found
    return OptimalPath(world.name, float(length), tuple((float(x), float(y)) for x, y in points), gap_m)


# ---------------------------------------------------------------------------- records

class _JsonRecord:
    """to_json/from_json for the flat frozen dataclasses stored in results.json."""

    def to_json(self) -> dict[str, Any]:
        return {k: _clean(v) for k, v in asdict(self).items()}  # type: ignore[call-overload]

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> Self:
        """Fields with a default were added later: a file written before them still loads."""
        known = fields(cls)  # type: ignore[arg-type]
        missing = [f.name for f in known if f.name not in data
                   and f.default is MISSING and f.default_factory is MISSING]
        if missing:
            raise ValueError(f"{cls.__name__} lacks {', '.join(missing)}")
        return cls(**{f.name: data[f.name] for f in known if f.name in data})


@dataclass(frozen=True)
class RunRecord(_JsonRecord):
    """One row of ``results.json["runs"]``; ``None`` stands for "not defined" (never NaN)."""

    world: str
    algorithm: str
    sensors: str
    outcome: str
    path_length_m: float | None
    time_s: float | None
    optimal_length_m: float | None
    straight_line_m: float
    min_clearance_m: float | None
    steps: int
    planner_step_ms_p50: float | None
    planner_step_ms_p99: float | None
    trajectory_file: str | None
    reachable: bool
    noise_sigma_frac: float
    dropout_prob: float
    seed: int
    wall_time_s: float | None
    note: str
    path_ratio: float | None
    clearance_p5_m: float | None = None
    clearance_median_m: float | None = None
    params: ParamPoint = field(default_factory=dict)
    narrowest_gap_m: float | None = None   # the world's, for the rover's width (bench/gaps.py)

    @property
    def variant(self) -> str:
        return variant_name(self.algorithm, self.params)


def variant_name(algorithm: str, params: Mapping[str, Any]) -> str:
    """``iba`` without a sweep point, ``iba[follow_margin_m=0.3]`` with one."""
    label = point_label(params)
    return f"{algorithm}[{label}]" if label else algorithm


def path_ratio(outcome: str, path_length_m: float | None, optimal_m: float | None) -> float | None:
    if outcome != "reached" or path_length_m is None or optimal_m is None or optimal_m <= 0.0:
        return None
    return path_length_m / optimal_m


def make_record(spec: RunSpec, output: RunOutput, optimal: OptimalPath,
                trajectory_file: str | None) -> RunRecord:
    world, layout = spec.world, spec.config.sensors
    reachable = world.reachable if world.reachable is not None else optimal.length_m is not None
    res = output.result
    record = RunRecord(
        world=world.name, algorithm=spec.algorithm, sensors=layout.name, outcome="error",
        path_length_m=None, time_s=None, optimal_length_m=optimal.length_m,
        straight_line_m=world.straight_line_m, min_clearance_m=None, steps=0,
        planner_step_ms_p50=None, planner_step_ms_p99=None, trajectory_file=None,
        reachable=reachable, noise_sigma_frac=layout.noise_sigma_frac,
        dropout_prob=layout.dropout_prob, seed=spec.seed, wall_time_s=None, note=output.error,
        path_ratio=None, params=dict(spec.params), narrowest_gap_m=optimal.narrowest_gap_m)
    if res is None:
        return record
    return replace(record, outcome=res.outcome, path_length_m=res.path_length_m,
                   time_s=res.time_s, min_clearance_m=res.min_clearance_m,
                   clearance_p5_m=res.clearance_p5_m, clearance_median_m=res.clearance_median_m,
                   steps=res.steps,
                   planner_step_ms_p50=res.planner_step_ms_p50,
                   planner_step_ms_p99=res.planner_step_ms_p99,
                   trajectory_file=trajectory_file, wall_time_s=res.wall_time_s, note=res.note,
                   path_ratio=path_ratio(res.outcome, res.path_length_m, optimal.length_m))


def _clean(value: Any) -> Any:
    """JSON-safe: non-finite floats become None, floats are rounded to micro-units."""
    if isinstance(value, float):
        return round(value, 6) if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    return value


def clean_json(value: Any) -> Any:
    """Public form of the NaN/inf scrubber, for documents assembled elsewhere."""
    return _clean(value)


# ---------------------------------------------------------------------------- summary

@dataclass(frozen=True)
class GroupSummary(_JsonRecord):
    """Aggregates of every run of one algorithm with one sensor layout (and one sweep point)."""

    algorithm: str
    sensors: str
    runs: int
    reached: int
    unreachable: int
    collision: int
    timeout: int
    error: int
    reachable_runs: int
    success_rate_reachable: float | None
    unreachable_runs: int
    unreachable_correct: int
    correct_unreachable_rate: float | None
    ratio_mean: float | None
    ratio_median: float | None
    time_mean_s: float | None          # over reached runs
    planner_step_ms_p99: float | None  # the worst per-run 99th percentile
    sim_time_s: float
    wall_time_s: float
    speed_factor: float | None
    clearance_min_m: float | None = None     # the smallest of any run
    clearance_p5_m: float | None = None      # median over runs of each run's 5th percentile
    clearance_median_m: float | None = None  # median over runs of each run's median
    params: ParamPoint = field(default_factory=dict)

    @property
    def variant(self) -> str:
        return variant_name(self.algorithm, self.params)


def summarise(records: Iterable[RunRecord]) -> list[GroupSummary]:
    """One summary per (algorithm, sensors, sweep point), in order of first appearance."""
    groups: dict[tuple[str, str, str], list[RunRecord]] = {}
    for r in records:
        groups.setdefault((r.algorithm, r.sensors, point_label(r.params)), []).append(r)
    return [_summarise_group(alg, sensors, rs) for (alg, sensors, _), rs in groups.items()]


def _median_of(values: Iterable[float | None]) -> float | None:
    present = [v for v in values if v is not None]
    return statistics.median(present) if present else None


def _summarise_group(algorithm: str, sensors: str, rs: list[RunRecord]) -> GroupSummary:
    def count(outcome: str, among: list[RunRecord] = rs) -> int:
        return sum(1 for r in among if r.outcome == outcome)

    on_reachable = [r for r in rs if r.reachable]
    on_unreachable = [r for r in rs if not r.reachable]
    ratios = [r.path_ratio for r in rs if r.path_ratio is not None]
    times = [r.time_s for r in rs if r.outcome == "reached" and r.time_s is not None]
    p99s = [r.planner_step_ms_p99 for r in rs if r.planner_step_ms_p99 is not None]
    sim = sum(r.time_s for r in rs if r.time_s is not None)
    wall = sum(r.wall_time_s for r in rs if r.wall_time_s is not None)
    reached_ok = count("reached", on_reachable)
    unreachable_ok = count("unreachable", on_unreachable)
    return GroupSummary(
        algorithm=algorithm, sensors=sensors, runs=len(rs), reached=count("reached"),
        unreachable=count("unreachable"), collision=count("collision"),
        timeout=count("timeout"), error=count("error"),
        reachable_runs=len(on_reachable),
        success_rate_reachable=_rate(reached_ok, len(on_reachable)),
        unreachable_runs=len(on_unreachable), unreachable_correct=unreachable_ok,
        correct_unreachable_rate=_rate(unreachable_ok, len(on_unreachable)),
        ratio_mean=statistics.fmean(ratios) if ratios else None,
        ratio_median=statistics.median(ratios) if ratios else None,
        time_mean_s=statistics.fmean(times) if times else None,
        planner_step_ms_p99=max(p99s) if p99s else None,
        sim_time_s=sim, wall_time_s=wall, speed_factor=sim / wall if wall > 0.0 else None,
        clearance_min_m=min((r.min_clearance_m for r in rs if r.min_clearance_m is not None),
                            default=None),
        clearance_p5_m=_median_of(r.clearance_p5_m for r in rs),
        clearance_median_m=_median_of(r.clearance_median_m for r in rs),
        params=dict(rs[0].params),
    )


def _rate(numerator: int, denominator: int) -> float | None:
    return numerator / denominator if denominator else None


# ---------------------------------------------------------------------------- files

def trajectory_name(world: str, algorithm: str, sensors: str,
                    params: Mapping[str, Any] | None = None) -> str:
    slug = point_slug(params or {})
    return f"{world}__{algorithm}{'__' + slug if slug else ''}__{sensors}.csv"


def write_trajectory(path: Path, rows: Iterable[TrajectoryRow]) -> None:
    """CSV with the header of :data:`TRAJECTORY_HEADER`; millimetre / millisecond precision."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="", encoding="utf-8") as f:
        out = csv.writer(f, lineterminator="\n")
        out.writerow(TRAJECTORY_HEADER)
        for r in rows:
            out.writerow([f"{r.t_s:.3f}", f"{r.x_m:.4f}", f"{r.y_m:.4f}", f"{r.yaw_rad:.5f}",
                          f"{r.speed_mps:.4f}", r.mode, f"{r.dist_to_goal_m:.4f}",
                          f"{r.clearance_m:.4f}"])


def read_trajectory(path: Path) -> list[TrajectoryRow]:
    """Rows of a trajectory CSV; one written before the clearance column has NaN there."""
    with path.open(newline="", encoding="utf-8") as f:
        reader = csv.reader(f)
        header = next(reader, None)
        if header is None or tuple(header) not in (TRAJECTORY_HEADER, _OLD_TRAJECTORY_HEADER):
            raise ValueError(f"{path}: expected the header {','.join(TRAJECTORY_HEADER)}")
        rows = []
        for t, x, y, yaw, v, mode, d, *clearance in reader:
            rows.append(TrajectoryRow(float(t), float(x), float(y), float(yaw), float(v), mode,
                                      float(d), float(clearance[0]) if clearance else math.nan))
        return rows


def runs_csv_header(records: Sequence[RunRecord]) -> list[str]:
    """The run record's fields, with one ``param.NAME`` column per swept parameter."""
    names = [f.name for f in fields(RunRecord) if f.name != "params"]
    swept = list(dict.fromkeys(k for r in records for k in r.params))
    return ["variant", *names, *(f"param.{k}" for k in swept)]


def write_runs_csv(path: Path, records: Sequence[RunRecord]) -> None:
    """One row per run (the runs of results.json, flat); empty cells where a value is None."""
    header = runs_csv_header(records)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="", encoding="utf-8") as f:
        out = csv.writer(f, lineterminator="\n")
        out.writerow(header)
        for r in records:
            doc = r.to_json()
            row = {**doc, "variant": r.variant, **{f"param.{k}": v for k, v in r.params.items()}}
            out.writerow(["" if row.get(h) is None else row[h] for h in header])


# ---------------------------------------------------------------------------- execution

def execute(specs: Sequence[RunSpec], worlds: Sequence[World], radius_m: float, jobs: int,
            on_optimal: Callable[[OptimalPath], None],
            on_run: Callable[[RunSpec, RunOutput], None],
            cluster: ClusterAddress | None = None,
            on_cluster_ready: Callable[[int, str], None] | None = None) -> None:
    """Compute every world's reference path and run every spec, reporting each as it finishes.

    With ``cluster`` the tasks go to Dask (:mod:`rover_iba.bench.cluster`) and ``jobs`` is not
    used. Otherwise, with ``jobs == 1`` everything runs in this process, in order (easiest to
    debug), and with more the reference paths and the episodes share one pool of ``jobs``
    processes. Callbacks run in this process. Results depend on none of this: every episode is
    seeded by its spec.
    """
    if cluster is not None:
        from rover_iba.bench.cluster import execute_on_cluster

        execute_on_cluster(cluster, specs, worlds, radius_m, on_optimal, on_run, on_cluster_ready)
        return
    if jobs <= 1:
        done: set[str] = set()
        for spec in specs:
            if spec.world.name not in done:
                on_optimal(compute_optimal(spec.world, radius_m))
                done.add(spec.world.name)
            on_run(spec, execute_run(spec))
        for w in worlds:
            if w.name not in done:
                on_optimal(compute_optimal(w, radius_m))
        return
    by_index = {s.index: s for s in specs}
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        pending: set[Future[Any]] = {pool.submit(compute_optimal, w, radius_m) for w in worlds}
        pending |= {pool.submit(execute_run, s) for s in specs}
        try:
            for fut in as_completed(pending):
                value = fut.result()
                if isinstance(value, OptimalPath):
                    on_optimal(value)
                else:
                    on_run(by_index[value.spec_index], value)
        except BaseException:
            for fut in pending:
                fut.cancel()
            raise
