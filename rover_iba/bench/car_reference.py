"""A car's reference path: Reeds-Shepp curves searched by OMPL's RRT*, for the car benchmark.

The disc optimum with the car's width (:mod:`rover_iba.bench.optimal`, radius = half the width)
is a lower bound on any car path: it ignores the turning radius and the body's length. This
module gives the other side: a path the car itself can drive (forward and reverse arcs of the
minimum turning radius and straight lines: Reeds and Shepp, "Optimal paths for a car that goes
both forwards and backwards", Pacific J. Math. 145(2), 1990), its rectangle clear of every solid
at every pose, found by RRT* (Karaman and Frazzoli, "Sampling-based algorithms for optimal motion
planning", IJRR 30(7), 2011) in the Open Motion Planning Library (OMPL, Sucan, Moll and Kavraki,
IEEE RAM 19(4), 2012; the ``ompl`` package on PyPI, an optional extra: ``pip install -e '.[car]'``).
RRT* with a time budget is anytime: its length is an upper bound on the car's optimum that comes
down with time, so the benchmark reports the planner's path against both and says which is which.

Validity is exact for the rectangle (:func:`rover_iba.geometry.box_clearance`); motions are
checked every ``CHECK_M`` along the curve. The goal is reached within the planners' goal tolerance
at any heading (OMPL ``GoalStates`` at ``GOAL_HEADINGS`` headings, the best of them kept).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from rover_iba.config import VehicleLimits, load_rover_config
from rover_iba.geometry import box_clearance
from rover_iba.world import World, load_world

CHECK_M = 0.05
GOAL_HEADINGS = 8
DEFAULT_BUDGET_S = 5.0


@dataclass(frozen=True)
class CarReference:
    world: str
    length_m: float | None      # None: none found within the budget (not proof there is none)
    budget_s: float
    planner: str = "RRTstar over ReedsSheppStateSpace (OMPL)"


def ompl_available() -> bool:
    try:
        import ompl.base  # noqa: F401
    except ImportError:
        return False
    return True


def _extent(world: World) -> tuple[float, float, float, float]:
    if world.solids.boundary is not None:
        b = world.solids.boundary
        return float(b[:, 0].min()), float(b[:, 0].max()), float(b[:, 1].min()), float(b[:, 1].max())
    xs = [world.start.x_m, world.goal.x_m]
    ys = [world.start.y_m, world.goal.y_m]
    for p in world.solids.polygons:
        xs += [float(p[:, 0].min()), float(p[:, 0].max())]
        ys += [float(p[:, 1].min()), float(p[:, 1].max())]
    pad = 5.0
    return min(xs) - pad, max(xs) + pad, min(ys) - pad, max(ys) + pad


def car_reference(world: World, vehicle: VehicleLimits, budget_s: float = DEFAULT_BUDGET_S,
                  goal_tolerance_m: float = 0.3, seed: int = 1, until_found_s: float = 0.0) -> CarReference:
    """The shortest Reeds-Shepp path RRT* finds within ``budget_s`` (OMPL's own wall-clock
    limit). With ``until_found_s``, a search that has no path yet goes on, a second at a time,
    for up to that much more: what a test wants, on a machine whose load it does not control."""
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou

    box = vehicle.body
    if box is None or not vehicle.is_car:
        raise ValueError("a car reference needs a car (steering = \"ackermann\" with a body)")
    ou.setLogLevel(ou.LOG_NONE)
    ou.RNG.setSeed(seed)
    space = ob.ReedsSheppStateSpace(vehicle.min_turn_radius_m)
    x0, x1, y0, y1 = _extent(world)
    bounds = ob.RealVectorBounds(2)
    bounds.setLow(0, x0)
    bounds.setHigh(0, x1)
    bounds.setLow(1, y0)
    bounds.setHigh(1, y1)
    space.setBounds(bounds)
    si = ob.SpaceInformation(space)
    solids = world.solids

    def valid(s: Any) -> bool:
        return box_clearance(solids, s.getX(), s.getY(), s.getYaw(), box.front_m, box.rear_m,
                             box.half_width_m) >= 0.0

    si.setStateValidityChecker(valid)
    si.setStateValidityCheckingResolution(CHECK_M / space.getMaximumExtent())
    si.setup()
    start = space.allocState()
    start.setX(world.start.x_m)
    start.setY(world.start.y_m)
    start.setYaw(world.start.yaw_rad)
    goals = ob.GoalStates(si)
    for k in range(GOAL_HEADINGS):
        g = space.allocState()
        g.setX(world.goal.x_m)
        g.setY(world.goal.y_m)
        g.setYaw(-math.pi + k * math.tau / GOAL_HEADINGS)
        if valid(g):
            goals.addState(g)
    goals.setThreshold(goal_tolerance_m)
    pdef = ob.ProblemDefinition(si)
    pdef.addStartState(start)
    pdef.setGoal(goals)
    pdef.setOptimizationObjective(ob.PathLengthOptimizationObjective(si))
    planner = og.RRTstar(si)
    planner.setProblemDefinition(pdef)
    planner.setup()
    def exact(status: Any) -> bool:
        return bool(pdef.hasExactSolution()) if hasattr(pdef, "hasExactSolution") else "Exact" in str(status)

    found = exact(planner.solve(budget_s))
    deadline = time.monotonic() + until_found_s
    while not found and time.monotonic() < deadline:
        found = exact(planner.solve(1.0))   # RRT* goes on growing the same tree
    length = float(pdef.getSolutionPath().length()) if found else None
    return CarReference(world.name, length, budget_s)


def reference_markdown(results: dict[str, Any], references: list[dict[str, Any]]) -> str:
    """A "Car (Ackermann)" section: every reached run's path against the disc optimum with the
    car's width (a lower bound on the car's optimum) and against the Reeds-Shepp RRT* path (an
    upper bound on it), per world; ``results`` is a benchmark results.json of the car."""
    ref = {r["world"]: r["length_m"] for r in references}
    budget = max((float(r["budget_s"]) for r in references), default=0.0)
    runs = [r for r in results["runs"] if r["reachable"]]
    algorithms = sorted({r["algorithm"] for r in runs})
    lines = ["## Car (Ackermann): path against both yardsticks", "",
             f"Disc optimum: the shortest path of a disc as wide as the car (rover_iba/bench/optimal.py),"
             f" a lower bound. Reeds-Shepp: the shortest path OMPL's RRT* found for the car's rectangle"
             f" and turning radius in {budget:g} s per world (rover_iba/bench/car_reference.py), an upper"
             " bound on the car's optimum; – where it found none in that time. A ratio under 1 against"
             " it means the planner beat the search, not the car's optimum.", ""]
    head = ["world", "sensors", "disc optimum (m)", "Reeds-Shepp (m)"]
    for a in algorithms:
        head += [f"{a} (m)", f"{a} / disc", f"{a} / RS"]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    keys = sorted({(r["world"], r["sensors"]) for r in runs})
    for world, sensors in keys:
        optimum = next((r["optimal_length_m"] for r in runs if r["world"] == world), None)
        rs = ref.get(world)
        row = [world, sensors, f"{optimum:.1f}" if optimum else "–", f"{rs:.1f}" if rs else "–"]
        for a in algorithms:
            run = next((r for r in runs if (r["world"], r["sensors"], r["algorithm"]) == (world, sensors, a)), None)
            if run is None or run["outcome"] != "reached":
                row += [run["outcome"] if run else "–", "–", "–"]
                continue
            length = float(run["path_length_m"])
            row += [f"{length:.1f}", f"{length / optimum:.2f}" if optimum else "–",
                    f"{length / rs:.2f}" if rs else "–"]
        lines.append("| " + " | ".join(row) + " |")
    wrong = [f"{r['world']} ({r['algorithm']}, {r['sensors']}: {r['outcome']})" for r in results["runs"]
             if r["outcome"] != ("reached" if r["reachable"] else "unreachable")]
    lines += ["", "Short of the target (every reachable goal reached, every unreachable one reported): "
              + (", ".join(wrong) if wrong else "none") + "."]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m rover_iba.bench.car_reference", description=__doc__.split("\n\n")[0])
    p.add_argument("--vehicle", type=Path, default=Path("configs/rover-car.toml"))
    p.add_argument("--worlds", type=Path, nargs="+", required=True, help="world files or folders of them")
    p.add_argument("--budget-s", type=float, default=DEFAULT_BUDGET_S, help="RRT* time per world")
    p.add_argument("--json", type=Path, required=True)
    p.add_argument("--results", type=Path, help="a car benchmark's results.json, for --markdown")
    p.add_argument("--markdown", type=Path, help="write the paths against both yardsticks here")
    args = p.parse_args(argv)
    if (args.results is None) != (args.markdown is None):
        p.error("--results and --markdown go together")
    if not ompl_available():
        p.error("the ompl package is not installed (pip install -e '.[car]')")
    vehicle = load_rover_config(args.vehicle).vehicle
    files = sorted(f for w in args.worlds for f in ([w] if w.is_file() else w.glob("*.toml")))
    out = []
    for f in files:
        w = load_world(f)
        t0 = time.process_time()
        ref = car_reference(w, vehicle, args.budget_s) if w.reachable else CarReference(w.name, None, 0.0)
        out.append({**asdict(ref), "cpu_s": round(time.process_time() - t0, 2)})
        print(f"car_reference: {w.name}: {ref.length_m}", file=sys.stderr)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({"vehicle": str(args.vehicle), "references": out}, indent=1) + "\n")
    if args.results is not None and args.markdown is not None:
        args.markdown.parent.mkdir(parents=True, exist_ok=True)
        args.markdown.write_text(reference_markdown(json.loads(args.results.read_text()), out), encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
