"""Start sensitivity: one planner on each world from its start and from starts nudged by a
millimetre or half a milliradian, to show which outcomes flip with noise far below any sensor's;
and heading sensitivity: the same from its own start with the pose's yaw 1 or 2 degrees off the
truth, as a compass or an EKF's estimate is on a real rover (and on ArduPilot's SITL).

A reactive planner decides from thresholds, so a world can sit on a knife edge: a rover started
1 mm to one side reaches the goal, 1 mm to the other it times out. Such a world's result also
flips with the last bits of floating point (numpy's vector sin/cos differ between CPUs), so a
test that asserts it from one start holds on one machine and fails on the next. The table says
which worlds those are and how often each outcome came up.

    python -m rover_iba.bench.sensitivity --worlds configs/worlds --sensors configs/sensors/ardupilot8.toml
"""

from __future__ import annotations

import argparse
import math
import os
import time
from collections import Counter
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from rover_iba.bench.runner import run_episode
from rover_iba.config import load_rover_config
from rover_iba.types import Pose2D, wrap_angle
from rover_iba.world import World, load_world, load_worlds

# (x m, y m, yaw rad) added to the start (the world frame: x north, y east): the world's own,
# then four 1 mm moves and a turn
NUDGES: tuple[tuple[float, float, float], ...] = (
    (0.0, 0.0, 0.0), (0.001, 0.0, 0.0), (-0.001, 0.0, 0.0), (0.0, 0.001, 0.0), (0.0, -0.001, 0.0),
    (0.0, 0.0, 0.0005))
# heading errors, believed minus true (rad): 1 and 2 degrees either way (the table adds the own
# start's run, NUDGES[0], from the start table)
HEADING_ERRORS_RAD: tuple[float, ...] = tuple(math.radians(d) for d in (1.0, -1.0, 2.0, -2.0))


@dataclass(frozen=True)
class Trial:
    world: str
    nudge: tuple[float, float, float]
    outcome: str
    path_length_m: float
    heading_error_rad: float = 0.0


def nudged(world: World, nudge: tuple[float, float, float]) -> World:
    s = world.start
    return replace(world, start=Pose2D(s.x_m + nudge[0], s.y_m + nudge[1], wrap_angle(s.yaw_rad + nudge[2])))


def run_trial(world: World, algorithm: str, vehicle: Path, sensors: Path,
              nudge: tuple[float, float, float], heading_error_rad: float = 0.0) -> Trial:
    config = load_rover_config(vehicle, sensors)
    r = run_episode(nudged(world, nudge), algorithm, config, record=False, heading_error_rad=heading_error_rad)
    return Trial(world.name, nudge, r.outcome, r.path_length_m, heading_error_rad)


def truth(world: World) -> str:
    """What the world file says (worlds without the flag count as reachable, as in the tests)."""
    return "unreachable" if world.reachable is False else "reached"


def table(worlds: Sequence[World], trials: Sequence[Trial]) -> str:
    """Markdown: per world, how many starts gave the truth, every outcome's count and path range,
    and whether the outcome flipped."""
    lines = ["| world | truth | right | outcomes (count, path m) | flips |", "|---|---|---|---|---|"]
    for w in worlds:
        mine = [t for t in trials if t.world == w.name]
        counts = Counter(t.outcome for t in mine)
        parts = []
        for outcome, n in sorted(counts.items(), key=lambda kv: -kv[1]):
            paths = [t.path_length_m for t in mine if t.outcome == outcome]
            lo, hi = f"{min(paths):.1f}", f"{max(paths):.1f}"
            span = lo if lo == hi else f"{lo}-{hi}"
            parts.append(f"{outcome} {n} ({span})")
        right = counts.get(truth(w), 0)
        lines.append(f"| {w.name} | {truth(w)} | {right}/{len(mine)} | {', '.join(parts)} | "
                     f"{'yes' if len(counts) > 1 else ''} |")
    return "\n".join(lines) + "\n"


def section(worlds: Sequence[World], algorithm: str, vehicle: Path, sensors: Sequence[Path],
            jobs: int) -> str:
    """The docs/benchmarks.md sections: start sensitivity, then heading sensitivity, each with a
    table per sensor layout; the world's own start's run is in both."""
    out = [f"## Start sensitivity: {algorithm} from starts 1 mm apart\n",
           f"Each world from {len(NUDGES)} starts: its own, moved 1 mm north, south, east and west, and "
           f"turned by {NUDGES[-1][2] * 1000:.1f} mrad ({vehicle.name}; "
           "`python -m rover_iba.bench.sensitivity`, `make bench-sensitivity`). A world whose outcome "
           "flips here also flips with the last bits of floating point from one CPU to another.\n"]
    heading = [f"## Heading sensitivity: {algorithm} with its yaw 1-2 degrees off\n",
               f"Each world from its own start as it is and with the pose the planner is given turned by "
               f"{', '.join(f'{math.degrees(e):+.0f}' for e in HEADING_ERRORS_RAD)} degrees from the "
               "truth, while the sensors and the wheels keep the truth (`run_episode(heading_error_rad=...)`): "
               "a compass or EKF yaw error. ArduPilot's SITL drove clutter's first 5 m 1.5-2.1 degrees off "
               "the heading the service steered (docs/ardupilot.md). \"right\" counts the runs that gave "
               "the world's truth; the path range shows a route that changes with the error.\n"]
    with ProcessPoolExecutor(max_workers=max(1, jobs)) as pool:
        for layout in sensors:
            futures = [pool.submit(run_trial, w, algorithm, vehicle, layout, n) for w in worlds for n in NUDGES]
            turned = [pool.submit(run_trial, w, algorithm, vehicle, layout, NUDGES[0], e)
                      for w in worlds for e in HEADING_ERRORS_RAD]
            started = [f.result() for f in futures]
            own = [t for t in started if t.nudge == NUDGES[0]]
            out += [f"### {layout.stem}\n", table(worlds, started)]
            heading += [f"### {layout.stem}\n", table(worlds, own + [f.result() for f in turned])]
    stamp = (f"Generated {time.strftime('%Y-%m-%d')} on this machine ({os.cpu_count()} CPUs, numpy "
             f"{np.__version__}).\n")
    return "\n".join([*out, stamp, *heading, stamp])


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m rover_iba.bench.sensitivity", description=__doc__.split("\n\n")[0])
    ap.add_argument("--worlds", type=Path, nargs="+", required=True, help="world files or directories of them")
    ap.add_argument("--algorithm", default="iba")
    ap.add_argument("--vehicle", type=Path, default=Path("configs/rover.toml"))
    ap.add_argument("--sensors", required=True, help="comma-separated sensor layout files")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--markdown", type=Path, help="write the section here too")
    args = ap.parse_args(argv)
    worlds = [w for p in args.worlds for w in (load_worlds(p) if p.is_dir() else [load_world(p)])]
    text = section(worlds, args.algorithm, args.vehicle, [Path(s) for s in args.sensors.split(",")], args.jobs)
    print(text, end="")
    if args.markdown:
        args.markdown.parent.mkdir(parents=True, exist_ok=True)
        args.markdown.write_text(text, encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
