"""``make demo``: the bundled SITL on a world and the companion service against it over UDP.

    python -m sitl.rigs.demo [--world configs/worlds/paper.toml] [--speedup 10] [--out out/demo]

Both run as their own processes on loopback, exactly as on a bench with ArduPilot's SITL: the
SITL sends to a free UDP port where ``rover-iba --connect udp:...`` listens. At the end it prints
the outcome, time and path length (the service's and the SITL's ground truth) and draws the
run (``out/demo/live_run.png``) from the SITL's trajectory.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from rover_iba.world import load_world
from sitl.ports import free_udp_port

ROOT = Path(__file__).resolve().parents[2]
EXIT_MEANING = {0: "goal reached", 1: "vehicle not ready", 2: "bad usage", 3: "goal unreachable",
                4: "link lost", 5: "pilot took control", 130: "interrupted"}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sitl.rigs.demo", description=__doc__.split("\n\n")[0])
    p.add_argument("--world", type=Path, default=ROOT / "configs/worlds/paper.toml")
    p.add_argument("--vehicle", type=Path, default=ROOT / "configs/rover.toml")
    p.add_argument("--speedup", type=float, default=10.0)
    p.add_argument("--planner", default="iba")
    p.add_argument("--out", type=Path, default=Path("out/demo"))
    args = p.parse_args(argv)
    world = load_world(args.world)
    args.out.mkdir(parents=True, exist_ok=True)
    traj, stats = args.out / "sitl_trajectory.csv", args.out / "service_stats.json"
    port = free_udp_port()
    with open(args.out / "sitl.log", "w") as sitl_log:
        sitl = subprocess.Popen([sys.executable, "-m", "sitl.cli", "--world", str(args.world), "--vehicle",
                                 str(args.vehicle), "--no-tcp", "--out", f"udp:127.0.0.1:{port}", "--speedup",
                                 str(args.speedup), "--lidar-hz", "20", "--trajectory", str(traj)],
                                cwd=ROOT, stdout=subprocess.DEVNULL, stderr=sitl_log)
    print(f"SITL: world {world.name}, x{args.speedup:g}, sending to udp:127.0.0.1:{port} (pid {sitl.pid})")
    cmd = [sys.executable, "-m", "rover_iba.cli", "--connect", f"udp:127.0.0.1:{port}", "--config",
           str(args.vehicle), "--goal", f"{world.goal.x_m},{world.goal.y_m}", "--planner", args.planner,
           "--arm", "--speedup", str(args.speedup), "--stats", str(stats)]
    print("service: " + " ".join(["rover-iba", *cmd[3:]]))
    t0 = time.monotonic()
    try:
        code = subprocess.call(cmd, cwd=ROOT, timeout=600)
    finally:
        if sitl.poll() is None:
            os.kill(sitl.pid, signal.SIGTERM)
        sitl.wait(20)
    wall = time.monotonic() - t0
    st = json.loads(stats.read_text()) if stats.exists() else {}
    rows = list(csv.DictReader(traj.open()))
    xy = np.array([(float(r["x_m"]), float(r["y_m"])) for r in rows])
    truth_m = float(np.sum(np.hypot(*np.diff(xy, axis=0).T))) if len(xy) > 1 else 0.0
    collisions = sum(1 for r in rows if r["collided"] != "0")
    print()
    print(f"outcome:      {EXIT_MEANING.get(code, code)} (exit {code})")
    print(f"time:         {st.get('time_s', float('nan')):.1f} s simulated ({wall:.1f} s wall), "
          f"straight line {world.straight_line_m:.1f} m")
    print(f"path length:  {st.get('path_length_m', float('nan')):.1f} m as the service saw it, "
          f"{truth_m:.1f} m ground truth")
    print(f"collisions:   {collisions}")
    if st.get("latency_ms_p99") is not None:
        print(f"range message -> setpoint: p50 {st['latency_ms_p50']:.2f} ms, p99 {st['latency_ms_p99']:.2f} ms")
    picture = args.out / "live_run.png"
    try:
        from rover_iba.bench.plots import plot_live_run
        plot_live_run(picture, world, xy[:, 0], xy[:, 1],
                      f"{world.name}: {args.planner} over MAVLink, {EXIT_MEANING.get(code, code)}, {truth_m:.1f} m")
        print(f"picture:      {picture}")
    except ImportError:
        print("picture:      (matplotlib not installed)")
    return 0 if code in (0, 3) else code


if __name__ == "__main__":
    sys.exit(main())
