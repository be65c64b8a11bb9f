"""The same planner three ways, world by world: offline, on the bundled SITL, on ArduPilot's own.

    python -m sitl.rigs.three_way --worlds paper,u-trap,h-shape,rooms,clutter,goal-enclosed \\
        --sensors configs/sensors/lidar72.toml,configs/sensors/ardupilot8.toml --out out/three-way

For each world and range layout: ``iba`` in the offline benchmark (rover_iba.bench.runner, the
pure planner on the pure simulator), then ``rover-iba`` as a process against the bundled SITL
(``rover-iba-sitl``), then against a genuine ArduRover SITL (``ARDUPILOT_ROVER_SITL``, skid-steer
model, the world attached; the head-to-head rig's ``run_one``). Paths and contacts come from each
run's ground truth (the bundled SITL's trajectory, the attached sensors' SIMSTATE track), measured
the same way (sitl/rigs/head_to_head.py ``measure``). Without a genuine SITL that column says so.
Writes results.json and summary.md.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from rover_iba.bench.runner import run_episode
from rover_iba.config import load_rover_config
from rover_iba.world import load_world
from sitl.ports import free_udp_port
from sitl.rigs.ardupilot import find_ardupilot
from sitl.rigs.head_to_head import default_limit_s, measure, read_truth, run_one
from sitl.rigs.processes import end_all

ROOT = Path(__file__).resolve().parents[2]
VEHICLE = ROOT / "configs" / "rover.toml"
EXIT = {0: "reached", 3: "unreachable"}


def time_limit_s(world_path: Path, sensors: Path) -> float:
    """One limit in simulated seconds for all three columns: the head-to-head rig's."""
    return default_limit_s(load_world(world_path), load_rover_config(VEHICLE, sensors).vehicle.max_speed_mps)


def classify(reached_in_truth: bool, truth_time_s: float | None, limit_s: float, said: str) -> str:
    """A run's outcome from its ground truth, within the limit, and what the service said."""
    if reached_in_truth and truth_time_s is not None and truth_time_s <= limit_s:
        return "reached"
    if reached_in_truth:
        return "timeout"
    if said == "reached":
        return "said reached, not in truth"
    return said


def bundled(world_path: Path, sensors: Path, speedup: float, work: Path, tolerance_m: float) -> dict[str, Any]:
    """rover-iba against the bundled SITL: outcome as the service said it, path from the truth.
    The wall budget is generous (the SITL may run slower than asked); the limit is simulated time."""
    world = load_world(world_path)
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    port = free_udp_port()
    traj = work / "truth.csv"
    limit_s = time_limit_s(world_path, sensors)
    with open(work / "sitl.log", "w") as log:
        sitl = subprocess.Popen([sys.executable, "-m", "sitl.cli", "--world", str(world_path), "--no-tcp",
                                 "--out", f"udp:127.0.0.1:{port}", "--sensors", str(sensors), "--lidar-hz", "20",
                                 "--trajectory", str(traj), "--speedup", f"{speedup:g}",
                                 "--stats", str(work / "sitl.json")],
                                cwd=ROOT, stdout=subprocess.DEVNULL, stderr=log)
    procs = [sitl]
    try:
        with open(work / "service.log", "w") as log:
            svc = subprocess.Popen([sys.executable, "-m", "rover_iba.cli", "--connect", f"udp:127.0.0.1:{port}",
                                    "--goal", f"{world.goal.x_m},{world.goal.y_m}", "--arm", "--speedup",
                                    f"{speedup:g}", "--stats", str(work / "service.json")],
                                   cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
        procs.append(svc)
        try:
            code: int | None = svc.wait(2.0 * limit_s / speedup + 60)
        except subprocess.TimeoutExpired:
            code = None
    finally:
        end_all(list(reversed(procs)), grace_s=10.0)
    truth = read_truth(traj)
    m = measure(truth, world, tolerance_m)
    sim_end_s = float(truth[-1, 0]) if len(truth) else 0.0
    said = EXIT.get(code, f"exit {code}") if code is not None else (
        "timeout" if sim_end_s >= limit_s else "wall budget ran out")
    sitl_stats = json.loads((work / "sitl.json").read_text()) if (work / "sitl.json").exists() else {}
    outcome = classify(bool(m["reached"]), m["time_s"], limit_s, said)
    return {"outcome": outcome, "path_m": m["path_length_m"] if outcome == "reached" else None,
            "contacts": m["contacts"], "speedup": sitl_stats.get("speedup_achieved")}


def table(results: list[dict[str, Any]]) -> str:
    def cell(r: dict[str, Any] | None) -> str:
        if r is None:
            return "not run"
        path = f", {r['path_m']:.1f} m" if r.get("path_m") is not None else ""
        touch = f", **{r['contacts']} contacts**" if r.get("contacts") else ""
        return f"{r['outcome']}{path}{touch}"

    lines = ["| world | sensors | offline | bundled SITL | genuine ArduPilot | genuine / offline path |",
             "|---|---|---|---|---|---|"]
    for r in results:
        g, o = r.get("genuine"), r["offline"]
        ratio = (f"{g['path_m'] / o['path_m']:.2f}" if g and g.get("path_m") and o.get("path_m") else "")
        lines.append(f"| {r['world']} | {r['sensors']} | {cell(o)} | {cell(r['bundled'])} | {cell(g)} | {ratio} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sitl.rigs.three_way", description=__doc__.split("\n\n")[0])
    p.add_argument("--worlds", default="paper,u-trap,h-shape,rooms,clutter,goal-enclosed")
    p.add_argument("--sensors", default="configs/sensors/lidar72.toml,configs/sensors/ardupilot8.toml")
    p.add_argument("--speedup", type=float, default=8.0)
    p.add_argument("--tolerance", type=float, default=0.5, help="goal reached within this (m) in ground truth")
    p.add_argument("--out", type=Path, default=Path("out/three-way"))
    args = p.parse_args(argv)
    build, why = find_ardupilot()
    if build is None:
        print(f"three_way: no genuine SITL ({why}): that column is left out", file=sys.stderr)
    args.out.mkdir(parents=True, exist_ok=True)
    results: list[dict[str, Any]] = []
    for name in filter(None, args.worlds.split(",")):
        world_path = Path(name) if name.endswith(".toml") else ROOT / "configs" / "worlds" / f"{name}.toml"
        world = load_world(world_path)
        for sensors_text in filter(None, args.sensors.split(",")):
            sensors = Path(sensors_text)
            t0 = time.monotonic()
            limit_s = time_limit_s(world_path, sensors)
            off = run_episode(world, "iba", load_rover_config(VEHICLE, sensors), time_limit_s=limit_s, record=False)
            row: dict[str, Any] = {
                "world": world.name, "sensors": sensors.stem, "time_limit_s": round(limit_s, 1),
                # the offline simulator stops at a contact: its outcome is then "collision"; its
                # path is the runner's own sum to the planner's goal tolerance
                "offline": {"outcome": off.outcome, "path_m": off.path_length_m if off.outcome == "reached" else None,
                            "contacts": int(off.outcome == "collision")}}
            try:
                row["bundled"] = bundled(world_path, sensors, args.speedup,
                                         args.out / "runs" / f"{world.name}__{sensors.stem}__bundled", args.tolerance)
            except Exception as exc:   # one broken run is a row that says so, not a lost table
                row["bundled"] = {"outcome": f"error: {exc}"[:80], "path_m": None, "contacts": 0}
            if build is not None:
                try:
                    g, _track = run_one(build, world_path, sensors, "iba", "rover-skid", args.speedup, args.out,
                                        args.tolerance, limit_s)
                    row["genuine"] = {"outcome": g.outcome,
                                      "path_m": g.path_length_m if g.outcome == "reached" else None,
                                      "contacts": g.contacts, "speedup": g.sitl_speedup}
                except Exception as exc:
                    row["genuine"] = {"outcome": f"error: {exc}"[:80], "path_m": None, "contacts": 0}
            row["wall_s"] = round(time.monotonic() - t0, 1)
            print(json.dumps(row), flush=True)
            results.append(row)
            (args.out / "results.json").write_text(json.dumps(results, indent=1) + "\n")
    (args.out / "summary.md").write_text(
        "## Three ways: offline, the bundled SITL, genuine ArduPilot\n\n"
        f"`make bench-three-way` (sitl/rigs/three_way.py): `iba` from each world's own start offline, as the "
        f"service on the bundled SITL, and on a genuine ArduRover SITL (skid-steer model, the world attached), "
        f"x{args.speedup:g}, one time limit in simulated seconds for all three (4 x straight-line time + 120 s); "
        f"paths from each run's ground truth (offline: the runner's own).\n\n" + table(results))
    print(table(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
