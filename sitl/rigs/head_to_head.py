"""rover-iba against ArduPilot's own avoidance, on ArduPilot's own SITL, the same worlds and ranges.

    python -m sitl.rigs.head_to_head --worlds paper,u-trap,h-shape,rooms,clutter,goal-enclosed \\
        --sensors configs/sensors/lidar72.toml --controllers iba,bendyruler,simple \\
        --model rover-skid --out out/ardupilot-h2h

Each run is a fresh genuine ArduRover SITL (``ARDUPILOT_ROVER_SITL``) with the world attached
(``rover-iba-sitl --attach``, ``PRX1_TYPE 2``), the same top speed for every controller
(``WP_SPEED`` = the vehicle's 0.44 m/s; CRUISE_SPEED / CRUISE_THROTTLE left as calibrated), and
one controller:

* ``iba``: ``rover-iba --goal ... --arm`` driving GUIDED speed + turn-rate setpoints;
  ArduPilot's simple avoidance off (it would stop the rover 2 m from every wall it follows).
* ``bendyruler``: ArduPilot's BendyRuler path planner (``OA_TYPE 1``, set in the defaults file
  since it needs a reboot), ``GUID_OPTIONS 64`` (bit 6: GUIDED position targets use the S-curve
  navigator, where Rover 4.3+ runs path planning; without it OA is skipped in GUIDED), one GUIDED
  position target at the goal. ``OA_BR_LOOKAHEAD 5`` and ``OA_MARGIN_MAX 0.75``: the body of a
  0.3 m rover 0.45 m from obstacles, the gap rover-iba's follower keeps. Simple avoidance off.
* ``simple``: no planner: a straight GUIDED position target and ArduPilot's simple avoidance
  (``AVOID_ENABLE 3`` with the proximity data, ``AVOID_MARGIN 0.5``): what a user gets without one.

A run is *reached* when the true pose (the attached sensors' SIMSTATE trajectory) comes within
``--tolerance`` of the goal, *unreachable* when rover-iba says so, *timeout* at the time limit, and
every run records its true path length, time (from the first motion), minimum clearance and
contacts (body overlapping an obstacle). ``path/optimal`` divides by the shortest path for the
disc (rover_iba/bench/optimal.py). Writes results.json, results.csv, summary.md and one figure per
world (paths of every controller).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rover_iba.bench.optimal import shortest_path
from rover_iba.config import load_rover_config
from rover_iba.world import World, load_world
from sitl.rigs.ardupilot import ArduPilotBuild, find_ardupilot, start_ardupilot

ROOT = Path(__file__).resolve().parents[2]
CONTROLLERS = ("iba", "bendyruler", "simple")
COMMON = {"WP_SPEED": 0.44, "WP_RADIUS": 0.3}
PARAMS: dict[str, dict[str, float]] = {
    "iba": {"AVOID_ENABLE": 0},
    "bendyruler": {"AVOID_ENABLE": 0, "OA_TYPE": 1, "GUID_OPTIONS": 64, "OA_BR_LOOKAHEAD": 5.0,
                   "OA_MARGIN_MAX": 0.75},
    "simple": {"AVOID_ENABLE": 3, "AVOID_MARGIN": 0.5},
}
MOTION_MPS = 0.05


@dataclass
class H2HResult:
    world: str
    sensors: str
    model: str
    controller: str
    outcome: str                 # reached | unreachable | timeout | error
    time_s: float | None         # SITL seconds from the first motion to the goal
    path_length_m: float | None
    optimal_m: float | None
    path_ratio: float | None
    min_clearance_m: float | None
    contacts: int
    sitl_speedup: float
    wall_s: float
    note: str = ""


def read_truth(path: Path) -> np.ndarray:
    """A ground-truth CSV as rows of (t, x, y, clearance, collided): the attached sensors' (with
    clearance) or the bundled SITL's (without: NaN). A row cut short (a process that had to be
    killed) is not a reading."""
    rows = []
    if path.exists():
        with path.open() as f:
            for r in csv.DictReader(f):
                if None in r.values() or "" in r.values():
                    continue
                rows.append((float(r["t_s"]), float(r["x_m"]), float(r["y_m"]),
                             float(r.get("clearance_m", "nan")), int(r["collided"])))
    return np.array(rows, dtype=np.float64).reshape(-1, 5)


def default_limit_s(world: World, max_speed_mps: float) -> float:
    """A run's time limit in simulated seconds: 4 x the straight-line time + 120 s."""
    return 4.0 * world.straight_line_m / max_speed_mps + 120.0


def measure(truth: np.ndarray, world: World, tolerance_m: float) -> dict[str, Any]:
    """From the ground truth: start of motion, arrival, path length (5 cm decimated, so the
    1 cm quantisation of SIMSTATE's lat/lon does not add up), minimum clearance, contacts."""
    if not len(truth):
        return {"reached": False, "time_s": None, "path_length_m": None, "min_clearance_m": None, "contacts": 0}
    t, x, y, clear, hit = truth.T
    moved = np.hypot(x - x[0], y - y[0]) > MOTION_MPS
    start = int(np.argmax(moved)) if moved.any() else len(t) - 1
    dist = np.hypot(x - world.goal.x_m, y - world.goal.y_m)
    arrived = np.nonzero(dist <= tolerance_m)[0]
    end = int(arrived[0]) if len(arrived) else len(t) - 1
    px, py = [x[start]], [y[start]]
    for i in range(start + 1, end + 1):
        if math.hypot(x[i] - px[-1], y[i] - py[-1]) >= 0.05:
            px.append(x[i])
            py.append(y[i])
    length = float(np.sum(np.hypot(np.diff(px), np.diff(py))))
    contacts = int(np.sum(np.diff(np.concatenate(([0], hit[: end + 1]))) > 0))
    return {"reached": bool(len(arrived)), "time_s": float(t[end] - t[start]) if len(arrived) else None,
            "path_length_m": length, "min_clearance_m": float(clear[: end + 1].min()), "contacts": contacts,
            "track": (x[: end + 1], y[: end + 1])}


class Gcs:
    """The ground-station side of the ArduPilot controllers (SERIAL0, channel 0)."""

    def __init__(self, port: int) -> None:
        os.environ.setdefault("MAVLINK20", "1")
        from pymavlink import mavutil
        self.M = mavutil.mavlink
        self.conn: Any = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255,
                                                    source_component=190, dialect="ardupilotmega")
        self.latest: dict[str, Any] = {}
        self.texts: list[str] = []
        self._beat = 0.0

    def pump(self, seconds: float, until: Any = None) -> Any:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            if time.monotonic() - self._beat > 0.5:
                self._beat = time.monotonic()
                self.conn.mav.heartbeat_send(self.M.MAV_TYPE_GCS, self.M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            m = self.conn.recv_match(blocking=True, timeout=0.05)
            if m is None or m.get_type() == "BAD_DATA":
                continue
            self.latest[m.get_type()] = m
            if m.get_type() == "STATUSTEXT":
                self.texts.append(m.text)
            if until is not None and until(m):
                return m
        return None

    def command(self, cmd: int, *p: float, timeout_s: float = 3.0) -> int | None:
        args = list(p) + [0.0] * (7 - len(p))
        for _ in range(3):
            self.conn.mav.command_long_send(1, 1, cmd, 0, *args)
            ack = self.pump(timeout_s, lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd)
            if ack is not None:
                return int(ack.result)
        return None

    def close(self) -> None:
        self.conn.close()


def _drive_ardupilot(gcs: Gcs, goal_ned: tuple[float, float], limit_wall_s: float, tolerance_m: float) -> str:
    """Arm in GUIDED, send one position target at the goal (again every 2 s), watch the estimate."""
    M = gcs.M
    if gcs.pump(120, lambda m: m.get_type() == "HEARTBEAT") is None:
        return "error: no heartbeat"
    gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 100_000)
    gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_EKF_STATUS_REPORT, 500_000)
    if gcs.pump(120, lambda m: m.get_type() == "EKF_STATUS_REPORT" and m.flags & 16 and not m.flags & 1024) is None:
        return "error: no EKF position"
    gcs.command(M.MAV_CMD_DO_SET_MODE, 1, 15)
    deadline = time.monotonic() + 120
    while gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) != 0:
        if time.monotonic() > deadline:
            return "error: arming refused: " + "; ".join(gcs.texts[-3:])
        gcs.pump(1.0)
    end = time.monotonic() + limit_wall_s
    while time.monotonic() < end:
        gcs.conn.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 3580, goal_ned[0],
                                                        goal_ned[1], 0, 0, 0, 0, 0, 0, 0, 0, 0)
        near = gcs.pump(2.0, lambda m: m.get_type() == "LOCAL_POSITION_NED"
                        and math.hypot(m.x - goal_ned[0], m.y - goal_ned[1]) <= tolerance_m)
        if near is not None:
            gcs.pump(1.0)
            return "reached"
    return "timeout"


def run_one(build: ArduPilotBuild, world_path: Path, sensors: Path, controller: str, model: str, speedup: float,
            out: Path, tolerance_m: float, time_limit_s: float | None) -> tuple[H2HResult, Any]:
    world = load_world(world_path)
    work = out / "runs" / f"{world.name}__{sensors.stem}__{model}__{controller}"
    subprocess.run(["rm", "-rf", str(work)], check=False)
    work.mkdir(parents=True)
    # ArduPilot's default model is a car: the service (and the attached sensors' body) use the car config
    vehicle = ROOT / "configs" / ("rover-car.toml" if model == "rover" else "rover.toml")
    config = load_rover_config(vehicle, sensors)
    limit_s = time_limit_s if time_limit_s is not None else default_limit_s(world, config.vehicle.max_speed_mps)
    t0 = time.monotonic()
    ap = start_ardupilot(build, world, model=model, speedup=speedup, params={**COMMON, **PARAMS[controller]},
                         workdir=work, sensors=sensors, world_path=world_path, trajectory=work / "truth.csv",
                         attach_stats=work / "attach.json", vehicle=vehicle if model == "rover" else None)
    goal = (world.goal.x_m - world.start.x_m, world.goal.y_m - world.start.y_m)
    note = ""
    try:
        if controller == "iba":
            log = work / "service.log"
            with open(log, "w") as f:
                svc = subprocess.Popen([sys.executable, "-m", "rover_iba.cli", "--connect",
                                        f"udp:127.0.0.1:{ap.service_port}", "--goal", f"{goal[0]},{goal[1]}",
                                        "--arm", "--speedup", f"{speedup:g}", "--stats", str(work / "service.json"),
                                        "--config", str(vehicle)],
                                       cwd=ROOT, stdout=f, stderr=subprocess.STDOUT)
            try:
                code = svc.wait(limit_s / speedup + 120)
            except subprocess.TimeoutExpired:
                svc.kill()
                svc.wait(5)
                code = None
            said = {0: "reached", 3: "unreachable"}.get(code if code is not None else -1, f"exit {code}")
            note = log.read_text().strip().splitlines()[-1] if log.exists() else ""
        else:
            gcs = Gcs(ap.gcs_port)
            try:
                said = _drive_ardupilot(gcs, goal, limit_s / speedup + 60, tolerance_m)
            finally:
                gcs.close()
    finally:
        ap.stop()
    attach = json.loads((work / "attach.json").read_text()) if (work / "attach.json").exists() else {}
    m = measure(read_truth(work / "truth.csv"), world, tolerance_m)
    outcome = "reached" if m["reached"] else ("unreachable" if said == "unreachable" else
                                              "timeout" if said in ("timeout", "exit None") else said)
    if outcome == "reached" and m["time_s"] is not None and m["time_s"] > limit_s:
        outcome = "timeout"
    best = shortest_path(world, config.vehicle.radius_m)
    optimal = best[0] if best else None
    ratio = (m["path_length_m"] / optimal) if (optimal and outcome == "reached" and m["path_length_m"]) else None
    result = H2HResult(world.name, sensors.stem, model, controller, outcome, m["time_s"], m["path_length_m"],
                       optimal, ratio, m["min_clearance_m"], m["contacts"], float(attach.get("speedup_achieved", 0.0)),
                       time.monotonic() - t0, note[:200])
    return result, m.get("track")


def summary(results: list[H2HResult]) -> str:
    lines = ["| world | sensors | model | controller | outcome | time (s) | path (m) | path/optimal | "
             "min clearance (m) | contacts |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        lines.append(f"| {r.world} | {r.sensors} | {r.model} | {r.controller} | {r.outcome} | "
                     f"{'' if r.time_s is None else f'{r.time_s:.1f}'} | "
                     f"{'' if r.path_length_m is None else f'{r.path_length_m:.1f}'} | "
                     f"{'' if r.path_ratio is None else f'{r.path_ratio:.2f}'} | "
                     f"{'' if r.min_clearance_m is None else f'{r.min_clearance_m:.2f}'} | {r.contacts} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sitl.rigs.head_to_head", description=__doc__.split("\n\n")[0])
    p.add_argument("--worlds", default="paper,u-trap,h-shape,rooms,clutter,goal-enclosed",
                   help="comma-separated world names (configs/worlds) or files")
    p.add_argument("--sensors", default="configs/sensors/lidar72.toml")
    p.add_argument("--controllers", default=",".join(CONTROLLERS))
    p.add_argument("--model", default="rover-skid", choices=("rover-skid", "rover"))
    p.add_argument("--speedup", type=float, default=5.0)
    p.add_argument("--tolerance", type=float, default=0.5, help="goal reached within this (m) in ground truth")
    p.add_argument("--time-limit", type=float, help="SITL seconds per run (default 4 x straight-line time + 120)")
    p.add_argument("--out", type=Path, default=Path("out/ardupilot-h2h"))
    args = p.parse_args(argv)
    build, why = find_ardupilot()
    if build is None:
        print(f"head_to_head: {why}", file=sys.stderr)
        return 2
    controllers = [c for c in args.controllers.split(",") if c]
    if bad := [c for c in controllers if c not in CONTROLLERS]:
        print(f"head_to_head: unknown controller {bad[0]!r} (expected {', '.join(CONTROLLERS)})", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    results: list[H2HResult] = []
    tracks: dict[str, list[tuple[str, Any]]] = {}
    for name in filter(None, args.worlds.split(",")):
        path = Path(name) if name.endswith(".toml") else ROOT / "configs" / "worlds" / f"{name}.toml"
        for controller in controllers:
            r, track = run_one(build, path, Path(args.sensors), controller, args.model, args.speedup, args.out,
                               args.tolerance, args.time_limit)
            print(f"{r.world:14s} {r.controller:11s} {r.outcome:12s} time {r.time_s} path {r.path_length_m} "
                  f"ratio {r.path_ratio} clearance {r.min_clearance_m} contacts {r.contacts} (x{r.sitl_speedup:.1f})",
                  flush=True)
            results.append(r)
            tracks.setdefault(str(path), []).append((controller, track))
            (args.out / "results.json").write_text(json.dumps([asdict(x) for x in results], indent=1) + "\n")
    with open(args.out / "results.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(asdict(results[0])))
        w.writeheader()
        for r in results:
            w.writerow(asdict(r))
    (args.out / "summary.md").write_text(summary(results))
    _plots(args.out, tracks, Path(args.sensors).stem, args.model)
    return 0


def _plots(out: Path, tracks: dict[str, list[tuple[str, Any]]], sensors: str, model: str) -> None:
    try:
        from rover_iba.bench.plots import draw_world, require_matplotlib
        require_matplotlib()
        import matplotlib.pyplot as plt
    except Exception:   # plotting is an extra; the figures are optional
        return
    for path, runs in tracks.items():
        world = load_world(path)
        fig, ax = plt.subplots(figsize=(7, 6))
        draw_world(ax, world)
        for controller, track in runs:
            if track is not None:
                ax.plot(track[1], track[0], label=controller, linewidth=1.4)
        ax.set_title(f"{world.name} on ArduPilot's SITL ({model}, {sensors})")
        ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8, frameon=False)
        fig.savefig(out / f"{world.name}__{sensors}__{model}__h2h.png", bbox_inches="tight")
        plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
