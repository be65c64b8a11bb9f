"""Markdown from benchmark results: the run summary and the docs/benchmarks.md page.

:func:`summary_markdown` is what ``rover-iba-bench run --summary`` writes: per sensor layout, a
table of algorithms and a per-world table of time and path ratio. :func:`benchmarks_page`
builds ``docs/benchmarks.md`` from a saved ``results.json`` and copies the selected figures into
``docs/img/``; ``make bench-docs`` (``rover-iba-bench report``) runs it. Every number on the page
comes from the results file; the only numbers not measured here are the IBA paper's own
(Zohaib, Pasha, Javaid, Iqbal: 172 ft = 52.4 m straight line, 120 s without obstacles, DistBug
179 s, IBA 162 s), quoted as such.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from rover_iba.bench.plots import distance_figure_name, paths_figure_name
from rover_iba.bench.suite import GroupSummary, RunRecord
from rover_iba.bench.sweep import format_value

# The IBA paper's scene (Sec. 4 and Fig. 4): quoted, not measured here.
PAPER_STRAIGHT_LINE_M = 52.4
PAPER_TIMES_S = (("no obstacle", 120.0), ("DistBug", 179.0), ("IBA", 162.0))
PAPER_WORLD = "paper"
PAPER_IBA_OVER_DISTBUG = 162.0 / 179.0
# A ratio within this of the paper's counts as reproduced: its times are whole seconds, and
# 0.03 of 179 s is about 5 s.
RATIO_TOLERANCE = 0.03


def _num(value: float | None, spec: str = ".2f", suffix: str = "") -> str:
    return "–" if value is None else f"{value:{spec}}{suffix}"


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}" + ("" if n == 1 else "s")


def _fraction(numerator: int, denominator: int) -> str:
    return "–" if denominator == 0 else f"{numerator}/{denominator}"


def _table(header: Sequence[str], rows: Iterable[Sequence[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return lines


def _in_order(values: Iterable[str]) -> list[str]:
    return list(dict.fromkeys(values))


def run_cell(r: RunRecord) -> str:
    """One per-world table cell: time and ratio when reached, otherwise what happened."""
    if r.outcome == "reached":
        return f"{_num(r.time_s, '.1f')} s · {_num(r.path_ratio)}×"
    if r.outcome == "unreachable" and not r.reachable:
        return f"unreachable ✓ ({_num(r.time_s, '.0f')} s)"
    if r.outcome == "error":
        return "error"
    return f"{r.outcome} ({_num(r.time_s, '.0f')} s)"


CLEARANCE_HEADER = ("clearance min (m)", "p5 (m)", "median (m)")


def clearance_cells(g: GroupSummary) -> list[str]:
    return [_num(g.clearance_min_m), _num(g.clearance_p5_m), _num(g.clearance_median_m)]


def swept_names(groups: Iterable[GroupSummary]) -> list[str]:
    """The parameters some group was run with, in the order they first appear."""
    return _in_order(k for g in groups for k in g.params)


def _param_cells(g: GroupSummary, names: Sequence[str]) -> list[str]:
    return [format_value(g.params[n]) if n in g.params else "default" for n in names]


def summary_markdown(records: Sequence[RunRecord], groups: Sequence[GroupSummary],
                     heading_level: int = 2) -> str:
    """Per sensor layout: the algorithm table (a row per sweep point, if any), then time and
    path ratio per world."""
    h = "#" * heading_level
    lines: list[str] = []
    swept = swept_names(groups)
    for sensors in _in_order(g.sensors for g in groups):
        lines += [f"{h} Sensors: {sensors}", ""]
        rows = [[g.algorithm, *_param_cells(g, swept), _fraction(g.reached, g.reachable_runs),
                 _fraction(g.unreachable_correct, g.unreachable_runs), str(g.collision),
                 str(g.timeout) + (f" (+{g.error} errors)" if g.error else ""),
                 _num(g.ratio_mean), _num(g.ratio_median), _num(g.time_mean_s, ".1f"),
                 *clearance_cells(g), _num(g.planner_step_ms_p99, ".3f")]
                for g in groups if g.sensors == sensors]
        lines += _table(["algorithm", *swept, "reached", "unreachable ok", "collisions",
                         "timeouts", "mean ratio", "median ratio", "mean time (s)",
                         *CLEARANCE_HEADER, "p99 step (ms)"], rows)
        lines += ["", f"{h}# Per world ({sensors}): time · path ratio", ""]
        mine = [r for r in records if r.sensors == sensors]
        algorithms = _in_order(r.variant for r in mine)
        cells = {(r.world, r.variant): r for r in mine}
        world_rows = []
        for world in _in_order(r.world for r in mine):
            first = next(r for r in mine if r.world == world)
            world_rows.append([world, "yes" if first.reachable else "no",
                               _num(first.optimal_length_m, ".1f"),
                               *[run_cell(cells[(world, a)]) if (world, a) in cells else "–"
                                 for a in algorithms]])
        lines += _table(["world", "reachable", "shortest (m)", *algorithms], world_rows)
        lines.append("")
    lines += ["reached: reached / runs on reachable worlds; unreachable ok: reported unreachable"
              " / runs on unreachable worlds; ratio: path length / shortest path, over reached"
              " runs; mean time: over reached runs; clearance: body to the nearest solid,"
              " sampled every control step, the smallest of any run, then the median over runs"
              " of each run's 5th percentile and of its median; p99 step: the worst run's 99th"
              " percentile of planner step time.", ""]
    return "\n".join(lines)


# ---------------------------------------------------------------------------- results file

def load_results(path: Path) -> dict[str, Any]:
    """Read a results.json written by ``rover-iba-bench run``."""
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ValueError(f"{path}: cannot read: {exc.strerror or exc}") from exc
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON: {exc}") from exc
    if not isinstance(doc, dict) or not isinstance(doc.get("runs"), list):
        raise ValueError(f"{path}: expected a results document with a 'runs' list")
    return doc


def records_of(doc: Mapping[str, Any]) -> list[RunRecord]:
    return [RunRecord.from_json(r) for r in doc["runs"]]


def groups_of(doc: Mapping[str, Any]) -> list[GroupSummary]:
    return [GroupSummary.from_json(g) for g in doc["summary"]["groups"]]


# ---------------------------------------------------------------------------- the docs page

def _paper_section(records: Sequence[RunRecord], max_speed_mps: float | None,
                   figures: Mapping[tuple[str, str], tuple[str | None, str | None]]) -> list[str]:
    lines = ["## The paper's scene", "",
             "The IBA paper reports one scene: 172 ft (52.4 m) start to goal, 120 s without"
             " obstacles, DistBug 179 s, IBA 162 s (Bug1 and Bug2 slower, shown only in its"
             " figures). Its \"× straight line\" is time over the obstacle-free time.", ""]
    lines += _table(["source", "run", "time (s)", "× obstacle-free time"],
                    [["paper", name, f"{t:.0f}", f"{t / PAPER_TIMES_S[0][1]:.2f}"]
                     for name, t in PAPER_TIMES_S])
    lines.append("")
    ours = [r for r in records if r.world == PAPER_WORLD]
    if not ours:
        lines += [f"(No world named `{PAPER_WORLD}` in these results.)", ""]
        return lines
    free_s = ours[0].straight_line_m / max_speed_mps if max_speed_mps else None
    lines += [f"Here, world `{PAPER_WORLD}`: straight line {ours[0].straight_line_m:.1f} m,"
              f" obstacle-free time at full speed {_num(free_s, '.0f')} s.", ""]
    rows = []
    for r in ours:
        factor = (r.time_s / free_s) if (free_s and r.time_s is not None
                                         and r.outcome == "reached") else None
        rows.append([r.sensors, r.variant, r.outcome, _num(r.time_s, ".1f"), _num(factor),
                     _num(r.path_length_m, ".1f"), _num(r.path_ratio)])
    lines += _table(["sensors", "algorithm", "outcome", "time (s)", "× obstacle-free time",
                     "path (m)", "path ratio"], rows)
    lines.append("")
    for (world, sensors), (paths_img, dist_img) in figures.items():
        if world == PAPER_WORLD:
            lines += _figure_lines(world, sensors, paths_img, dist_img)
    return lines


# (label, planner here, the paper's time or None); the paper's DistBug is distbug-paper.
_PAPER_ROWS: tuple[tuple[str, str, float | None], ...] = (
    ("DistBug, the paper's rule", "distbug-paper", 179.0),
    ("IBA", "iba", 162.0),
    ("IBA, the paper's bare rules", "iba-paper", None),
    ("DistBug, Kamon & Rivlin's (the baseline elsewhere)", "distbug", None),
)


def paper_comparison_section(records: Sequence[RunRecord], max_speed_mps: float | None) -> list[str]:
    """IBA against the paper's own DistBug on the paper's scene, in the paper's terms."""
    ours = {(r.sensors, r.variant): r for r in records if r.world == PAPER_WORLD}
    if not any(v == "distbug-paper" for _, v in ours):
        return []
    free_paper = PAPER_TIMES_S[0][1]
    lines = ["## The paper's comparison: IBA against its DistBug", "",
             "The DistBug the paper measures IBA against leaves the edge where \"the distance of"
             " destination from its next position is greater than the corresponding distance"
             " from its current position\" (its section 2.3): at the first local minimum of the"
             " goal distance along the edge. That is `distbug-paper` here"
             " (rover_iba/planners/distbug.py); `distbug`, Kamon & Rivlin's rule, leaves as soon"
             " as the free range toward the goal promises progress and stays the baseline"
             " everywhere else on this page. × obstacle-free time: time to goal over the"
             " obstacle-free time (the paper's 120 s; here the straight line at full speed).", ""]
    rows = []
    verdicts = []
    for sensors in _in_order(s for s, _ in ours):
        any_run = next(r for (s, _), r in ours.items() if s == sensors)
        free_s = any_run.straight_line_m / max_speed_mps if max_speed_mps else None
        rows.append([sensors, "no obstacle", f"{free_paper:.0f}", _num(free_s, ".1f"), "1.00",
                     "1.00" if free_s else "–"])
        times: dict[str, float] = {}
        for label, planner, paper_s in _PAPER_ROWS:
            run = ours.get((sensors, planner))
            if run is None:
                continue
            reached = run.outcome == "reached" and run.time_s is not None
            if reached and run.time_s is not None:
                times[planner] = run.time_s
            here = _num(run.time_s, ".1f") if reached else f"{run.outcome}"
            factor = (_num(run.time_s / free_s) if reached and free_s and run.time_s is not None
                      else "–")
            rows.append([sensors, f"{label} (`{planner}`)", _num(paper_s, ".0f"), here,
                         _num(paper_s / free_paper if paper_s else None), factor])
        if "iba" in times and "distbug-paper" in times:
            ratio = times["iba"] / times["distbug-paper"]
            close = abs(ratio - PAPER_IBA_OVER_DISTBUG) <= RATIO_TOLERANCE
            kamon = (f"; against `distbug` it is {times['iba'] / times['distbug']:.3f}"
                     if "distbug" in times else "")
            # Which side of the ratio departs from the paper: both as × obstacle-free time.
            sides = ""
            if free_s:
                d_rel = (times["distbug-paper"] / free_s) / (179.0 / free_paper) - 1.0
                i_rel = (times["iba"] / free_s) / (162.0 / free_paper) - 1.0
                sides = (f" In × obstacle-free time the paper's DistBug here is {d_rel:+.0%} off"
                         f" the paper's, IBA {i_rel:+.0%}.")
            verdicts.append(
                f"- {sensors}: IBA / the paper's DistBug = {ratio:.3f} against the paper's"
                f" {PAPER_IBA_OVER_DISTBUG:.3f}: {'reproduced' if close else 'not reproduced'}"
                f" (within ±{RATIO_TOLERANCE} would count){kamon}.{sides}")
    lines += _table(["sensors", "run", "paper (s)", "here (s)", "paper × obstacle-free",
                     "here × obstacle-free"], rows)
    return [*lines, "", *verdicts, ""]


def _figure_lines(world: str, sensors: str, paths_img: str | None,
                  dist_img: str | None) -> list[str]:
    lines = []
    for kind, img in (("paths", paths_img), ("distance to goal", dist_img)):
        if img is None:
            lines.append(f"*Figure missing: {world}, {sensors}, {kind} — run the benchmark with"
                         " `--plots`, then `make bench-docs`.*")
        else:
            lines.append(f"![{world}, {sensors}: {kind}]({img})")
        lines.append("")
    return lines


def _iba_vs(records: Sequence[RunRecord], sensors: str) -> tuple[str, str]:
    """(IBA reached/reachable with collisions and timeouts, IBA and DistBug mean ratios)."""
    mine = [r for r in records if r.sensors == sensors]
    iba = [r for r in mine if r.variant == "iba"]
    reach = [r for r in iba if r.reachable]
    unreach = [r for r in iba if not r.reachable]
    outcome = (f"reached {sum(r.outcome == 'reached' for r in reach)}/{len(reach)},"
               f" unreachable reported {sum(r.outcome == 'unreachable' for r in unreach)}/{len(unreach)},"
               f" collisions {sum(r.outcome == 'collision' for r in iba)},"
               f" timeouts {sum(r.outcome == 'timeout' for r in iba)}")

    ratio = {(r.world, r.variant): r.path_ratio for r in mine
             if r.outcome == "reached" and r.path_ratio is not None}
    iba_worlds = {w for (w, a) in ratio if a == "iba"}
    dist_worlds = {w for (w, a) in ratio if a == "distbug"}
    # Compare on the worlds both reached: a planner that fails the hard ones must not look better.
    both = iba_worlds & dist_worlds

    def mean_ratio(algorithm: str, worlds: set[str]) -> str:
        values = [ratio[(w, algorithm)] for w in worlds]
        return _num(sum(values) / len(values) if values else None)

    if not dist_worlds:
        return outcome, f"IBA {mean_ratio('iba', iba_worlds)} ({len(iba_worlds)} worlds)"
    return outcome, (f"IBA {mean_ratio('iba', iba_worlds)} over its {len(iba_worlds)};"
                     f" on the {len(both)} both reached: IBA {mean_ratio('iba', both)},"
                     f" DistBug {mean_ratio('distbug', both)}")


CLEARANCE_TARGET_M = 0.25   # issue 11: at least this, where every gap is 2 × (radius + it) wide


def gap_radius_m(doc: Mapping[str, Any]) -> float | None:
    """The rover radius a results file's gaps are for; None where its worlds have no gaps
    (made before they were recorded), so its clearance target is "n/a", never guessed."""
    worlds = doc.get("worlds", [])
    if not worlds or any("narrowest_gap_m" not in w for w in worlds):
        return None
    radius = doc.get("meta", {}).get("vehicle", {}).get("radius_m")
    return float(radius) if isinstance(radius, (int, float)) else None


def clearance_target_cell(records: Sequence[RunRecord], sensors: str, radius_m: float | None) -> str:
    """IBA's minimum clearance against the target on the worlds whose narrowest gap allows it
    (``None`` there: no gap at all), with every world short of it named."""
    if radius_m is None:
        return "n/a"
    need = 2.0 * (radius_m + CLEARANCE_TARGET_M)
    iba = [r for r in records if r.sensors == sensors and r.variant == "iba" and r.outcome != "error"]
    wide = [r for r in iba if r.narrowest_gap_m is None or r.narrowest_gap_m >= need]
    short = sorted((r for r in wide if r.min_clearance_m is not None
                    and r.min_clearance_m < CLEARANCE_TARGET_M), key=lambda r: r.world)

    def said(r: RunRecord) -> str:   # a run that did not end as it should says how it ended
        ok = r.outcome == ("reached" if r.reachable else "unreachable")
        return f"{r.world} {r.min_clearance_m:.2f}" + ("" if ok else f" ({r.outcome})")

    cell = f"{len(wide) - len(short)}/{len(wide)}"
    return cell + (" (short: " + ", ".join(said(r) for r in short) + ")" if short else "")


def targets_section(records: Sequence[RunRecord],
                    extras: Sequence[tuple[str, Sequence[RunRecord]]],
                    radius_m: Mapping[str, float | None] | None = None) -> list[str]:
    """Issues 2's and 11's targets next to what these results show (computed, never typed in);
    ``radius_m``: per title ("public suite" or an extra's), its gap_radius_m."""
    rows = []
    for title, recs in [("public suite", records), *extras]:
        for sensors in _in_order(r.sensors for r in recs):
            outcome, ratio = _iba_vs(recs, sensors)
            cell = clearance_target_cell(recs, sensors, (radius_m or {}).get(title))
            rows.append([title, sensors, outcome, ratio, cell])
    lines = ["## IBA against the targets", "",
             "Targets: 100 % reached and 0 collisions on reachable worlds, every unreachable one"
             " reported (never a timeout), with both layouts, also with 2 % noise and dropouts;"
             " mean path ratio ≤ 1.25 and below DistBug's; minimum clearance ≥"
             f" {CLEARANCE_TARGET_M} m on every world whose narrowest gap the rover fits"
             f" (rover_iba/bench/gaps.py) is ≥ 2 × (radius + {CLEARANCE_TARGET_M} m), over every"
             " run however it ended.", ""]
    lines += _table(["worlds", "sensors", "IBA outcomes", "mean path ratio (reached worlds)",
                     f"min clearance ≥ {CLEARANCE_TARGET_M} m where gaps allow"], rows)
    paper = {(r.sensors, r.variant): r for r in records if r.world == PAPER_WORLD}
    for sensors in _in_order(r.sensors for r in records):
        times: dict[str, float] = {}
        for a in ("iba", "distbug", "bug2", "bug1"):
            run = paper.get((sensors, a))
            if run is not None and run.outcome == "reached" and run.time_s is not None:
                times[a] = run.time_s
        if "iba" in times and "distbug" in times:
            order = " < ".join(a for a, _ in sorted(times.items(), key=lambda kv: kv[1]))
            lines += ["", f"- `{PAPER_WORLD}`, {sensors}: IBA {times['iba']:.1f} s, DistBug"
                      f" {times['distbug']:.1f} s, ratio {times['iba'] / times['distbug']:.2f}"
                      f" (target ≤ 0.90); order by time: {order} (target iba < distbug < bug2 < bug1)."]
    return [*lines, ""]


def load_note(doc: Mapping[str, Any]) -> str:
    """The machine's load average while a results file was made, when it was recorded."""
    load = doc.get("meta", {}).get("load_average_1min")
    if not isinstance(load, Mapping):
        return ""
    return (f"Load average (1 min) on this machine at the start and end of the run:"
            f" {load.get('start', 0.0):.2f} / {load.get('end', 0.0):.2f} on"
            f" {doc.get('meta', {}).get('jobs', '?')} worker(s); timing figures slow with it.")


def extra_section(title: str, doc: Mapping[str, Any]) -> list[str]:
    """An extra results file (generated worlds, noise, timing): its algorithm tables only."""
    groups = groups_of(doc)
    swept = swept_names(groups)
    lines = [f"## {title}", ""]
    if load_note(doc):
        lines += [load_note(doc), ""]
    for sensors in _in_order(g.sensors for g in groups):
        rows = [[g.algorithm, *_param_cells(g, swept), _fraction(g.reached, g.reachable_runs),
                 _fraction(g.unreachable_correct, g.unreachable_runs), str(g.collision),
                 str(g.timeout), _num(g.ratio_mean), _num(g.ratio_median), *clearance_cells(g),
                 _num(g.planner_step_ms_p99, ".3f"), _num(g.speed_factor, ".0f")]
                for g in groups if g.sensors == sensors]
        lines += [f"### {sensors}", ""]
        lines += _table(["algorithm", *swept, "reached", "unreachable ok", "collisions",
                         "timeouts", "mean ratio", "median ratio", *CLEARANCE_HEADER,
                         "p99 step (ms)", "× real time"], rows)
        lines.append("")
    return lines


def benchmarks_page(doc: Mapping[str, Any], source: str,
                    figures: Mapping[tuple[str, str], tuple[str | None, str | None]],
                    extras: Sequence[tuple[str, Mapping[str, Any]]] = (),
                    sections: Sequence[str] = ()) -> str:
    """The whole docs/benchmarks.md; ``figures`` maps (world, sensors) to image links,
    ``extras`` are further (title, results) documents shown after the targets and ``sections``
    ready-made markdown (e.g. the SITL benchmark's) placed before the figures."""
    records = records_of(doc)
    groups = groups_of(doc)
    meta: Mapping[str, Any] = doc.get("meta", {})
    vehicle: Mapping[str, Any] = meta.get("vehicle", {})
    worlds = _in_order(r.world for r in records)
    algorithms = _in_order(r.algorithm for r in records)
    layouts = _in_order(r.sensors for r in records)
    noise = _in_order(f"σ {r.noise_sigma_frac:g} of range, dropout {r.dropout_prob:g}"
                      for r in records)
    lines = [
        "# Benchmarks", "",
        f"<!-- Generated by `make bench-docs` from {source}; edit rover_iba/bench/report.py"
        " or the hand-measured sections in docs/measured/, not this file (some hand-written"
        " text here has no source yet: CHANGELOG.md). -->", "",
        f"{len(records)} runs: {_count(len(worlds), 'world')} ×"
        f" {_count(len(algorithms), 'algorithm')} ({', '.join(algorithms)}) ×"
        f" {_count(len(layouts), 'sensor layout')} ({', '.join(layouts)}),"
        f" sensor noise {'; '.join(noise) or '–'}, seed {meta.get('seed', '–')}."
        f" Results of rover-iba {meta.get('rover_iba_version', '?')}, created"
        f" {meta.get('created_utc', '?')}. {load_note(doc)}".rstrip(), "",
        "## Reproduce", "",
        "```sh",
        "make bench        # every world, algorithm and sensor layout -> out/bench/",
        "make bench-scale  # --cluster local:2 against --jobs 2, runner speed -> out/bench-scale/",
        "make bench-car    # the car (configs/rover-car.toml) and its Reeds-Shepp references -> out/bench-car/",
        "make bench-docs   # this page and its figures in docs/img/",
        "```", "",
        "## Sweeps and clusters", "",
        "`--param NAME=V1,V2,...` (repeatable) runs every world and algorithm at every point of"
        " the grid the options span; NAME is a field of `PlannerParams`"
        " (rover_iba/planners/base.py) and a bad name or value is refused before anything runs."
        " Each run records its point (`params`), the tables have a row per point, and a run is"
        " the same whether it is alone or in a grid, on one machine or on many:"
        " each episode is fixed by its world, planner, layout, seed and point.", "",
        "```sh",
        "rover-iba-bench generate --count 1000 --seed 7 --out out/gen-1000",
        "rover-iba-bench run --worlds out/gen-1000 --algorithms iba,distbug \\",
        "  --param follow_margin_m=0.3,0.45,0.6 --param leave_confirm_steps=1,2 \\",
        "  --json out/sweep/results.json --csv out/sweep/runs.csv --summary out/sweep/summary.md",
        "```", "",
        "`--jobs N` runs it on N processes of this machine. `--cluster URL` sends the same tasks"
        " to Dask distributed (`pip install 'rover-iba[cluster]'`): `tcp://HOST:PORT` is a"
        " running scheduler, `local:N` a LocalCluster of N single-threaded worker processes on"
        " 127.0.0.1 (to try a sweep before sending it out). Worlds and configs travel with the"
        " tasks, so the workers need rover-iba installed (the same version: it is checked) but"
        " none of the files. Start the workers with one thread each, and without the"
        " allocator setting Dask's nanny gives them (`MALLOC_TRIM_THRESHOLD_`), which halves"
        " the episodes' speed (rover_iba/bench/cluster.py says why; `run` warns when a worker"
        " has it). Only a Dask config file can unset it:", "",
        "```yaml",
        "# ~/.config/dask/rover-iba.yaml on every worker machine",
        "distributed:",
        "  nanny:",
        "    pre-spawn-environ:",
        "      MALLOC_TRIM_THRESHOLD_: null",
        "```", "",
        "```sh",
        "dask scheduler                                  # on the head node: tcp://head:8786",
        "dask worker tcp://head:8786 --nworkers 8 --nthreads 1   # on each machine",
        "rover-iba-bench run --worlds out/gen-1000 --algorithms iba --cluster tcp://head:8786 \\",
        "  --param follow_margin_m=0.3,0.45,0.6 --json out/sweep/results.json",
        "```", "",
        "Results match `--jobs` on workers with the same rover-iba, numpy and CPU"
        " architecture. The progress bar advances as futures complete.", "",
        "## Set-up", "",
        "Each run is one simulated episode (rover_iba/bench/runner.py): the planner and a disc"
        " rover with unicycle kinematics in lockstep at the control rate, ranges ray-cast from"
        " the world. It ends *reached* or *unreachable* when the planner says so, *collision*"
        " when the body touches a solid and *timeout* at the time limit.", "",
    ]
    lines += _table(["vehicle", "value"], [[k, str(v)] for k, v in vehicle.items()])
    lines += ["", "## Metrics", "",
              "- **path ratio**: path length over the shortest collision-free path for the"
              " rover's radius (rover_iba/bench/optimal.py), reached runs only. A run ends"
              " once the rover is within the goal tolerance, so a perfect run scores just"
              " under 1.",
              "- **reached**: reached / runs on worlds whose goal is reachable;"
              " **unreachable ok**: reported unreachable / runs on worlds whose goal is not.",
              "- **mean time**: simulated seconds, reached runs only.",
              "- **clearance**: the gap between the body and the nearest solid (centre distance"
              " minus the rover's radius), sampled once per control step (so weighted by time)."
              " Per run its minimum, 5th percentile and median; per algorithm the smallest"
              " minimum of any run, then the median over runs of each run's 5th percentile and"
              " of its median. Percentiles are sample values, not interpolated.",
              "- **narrowest gap** (results.json, per world and run): the narrowest free-space"
              " distance between two solids that the body fits through (≥ its width), from the map"
              " (rover_iba/bench/gaps.py); none where none is found.",
              "- **p99 step**: the worst run's 99th percentile of one planner step, in"
              " milliseconds of this machine's wall clock. Runs made with as many processes as"
              " cores include the scheduler's preemptions (a few ms); the timing section, when"
              " present, is one process, meant for an otherwise idle machine; when other"
              " sessions share it, their load slows it too (the scale section, when present,"
              " gives the load average of its own runs).", ""]
    radii = {"public suite": gap_radius_m(doc), **{t: gap_radius_m(d) for t, d in extras}}
    lines += targets_section(records, [(t, records_of(d)) for t, d in extras], radii)
    lines += _paper_section(records, vehicle.get("max_speed_mps"), figures)
    lines += paper_comparison_section(records, vehicle.get("max_speed_mps"))
    lines += ["## All worlds", "", summary_markdown(records, groups, heading_level=3)]
    for title, extra in extras:
        lines += extra_section(title, extra)
    for section in sections:
        lines += [section.rstrip(), ""]
    others = [(k, v) for k, v in figures.items() if k[0] != PAPER_WORLD]
    if others:
        lines += ["## Figures", ""]
        for (world, sensors), (paths_img, dist_img) in others:
            lines += [f"### {world} ({sensors})", ""]
            lines += _figure_lines(world, sensors, paths_img, dist_img)
    return "\n".join(lines).rstrip() + "\n"


def copy_figures(records: Sequence[RunRecord], worlds: Sequence[str], plots_dir: Path,
                 img_dir: Path, page: Path) -> dict[tuple[str, str], tuple[str | None, str | None]]:
    """Copy the paths and distance figures of the chosen worlds; links relative to the page."""
    found: dict[tuple[str, str], tuple[str | None, str | None]] = {}
    layouts = _in_order(r.sensors for r in records)
    for world in worlds:
        for sensors in layouts:
            links: list[str | None] = []
            for name in (paths_figure_name(world, sensors), distance_figure_name(world, sensors)):
                src = plots_dir / name
                if src.is_file():
                    img_dir.mkdir(parents=True, exist_ok=True)
                    shutil.copyfile(src, img_dir / name)
                    links.append(Path(os.path.relpath(img_dir / name, page.parent)).as_posix())
                else:
                    links.append(None)
            found[(world, sensors)] = (links[0], links[1])
    return found


def main_report(argv: Sequence[str]) -> int:
    """``rover-iba-bench report``: regenerate docs/benchmarks.md from a results.json."""
    parser = argparse.ArgumentParser(prog="rover-iba-bench report",
                                     description="Write docs/benchmarks.md from results.json.")
    parser.add_argument("--json", required=True, type=Path, help="results.json of a run")
    parser.add_argument("--plots", type=Path, help="figures of that run (default: plots/ beside"
                        " the JSON)")
    parser.add_argument("--out", type=Path, default=Path("docs/benchmarks.md"))
    parser.add_argument("--img", type=Path, default=Path("docs/img"),
                        help="where the selected figures are copied")
    parser.add_argument("--extra", action="append", default=[], metavar="TITLE=JSON",
                        help="a further results.json shown in its own section (repeatable)")
    parser.add_argument("--section", action="append", default=[], type=Path, metavar="MARKDOWN",
                        help="a markdown file added as it is (repeatable), e.g. out/bench-sitl/sitl.md")
    parser.add_argument("--figures", help="comma-separated worlds whose figures go on the page"
                        f" (default: {PAPER_WORLD!r} when present)")
    try:
        args = parser.parse_args(list(argv))
    except SystemExit as exc:
        return int(exc.code or 0)
    try:
        doc = load_results(args.json)
        records = records_of(doc)
        groups_of(doc)
        extras: list[tuple[str, Mapping[str, Any]]] = []
        for item in args.extra:
            title, sep, path = item.partition("=")
            if not sep or not title or not path:
                raise ValueError(f"--extra: expected TITLE=results.json, got {item!r}")
            extra = load_results(Path(path))
            records_of(extra)
            groups_of(extra)
            extras.append((title, extra))
        sections = [path.read_text(encoding="utf-8") for path in args.section]
    except OSError as exc:
        print(f"rover-iba-bench report: error: {exc}", file=sys.stderr)
        return 2
    except (ValueError, KeyError, TypeError) as exc:
        print(f"rover-iba-bench report: error: {exc}", file=sys.stderr)
        return 2
    known = set(r.world for r in records)
    if args.figures is None:
        wanted = [PAPER_WORLD] if PAPER_WORLD in known else []
    else:
        wanted = [w for w in args.figures.split(",") if w]
    unknown = [w for w in wanted if w not in known]
    if unknown:
        print(f"rover-iba-bench report: error: --figures: no results for {', '.join(unknown)}",
              file=sys.stderr)
        return 2
    plots_dir = args.plots if args.plots is not None else args.json.parent / "plots"
    figures = copy_figures(records, wanted, plots_dir, args.img, args.out)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(benchmarks_page(doc, args.json.as_posix(), figures, extras, sections), encoding="utf-8")
    print(f"wrote {args.out}", file=sys.stderr)
    return 0
