"""How the offline benchmark scales: ``--cluster local:N`` against ``--jobs N``, and the runner's
speed on one core (optionally against an earlier commit).

    python -m sitl.rigs.bench_scale --out out/bench-scale [--worlds 100] [--seed 2027]
        [--jobs 2] [--repeats 2] [--before REV]

1. *Cluster against process pool.* Writes ``--worlds`` fresh worlds (``rover-iba-bench
   generate``, never the bundled ones) and runs IBA on all of them with the lidar layout, once
   with ``--jobs N`` and once with ``--cluster local:N`` per repeat, in the order ABBA... so
   that a drift in the machine's load falls on both alike. Wall time is the whole command as a
   user sees it (start-up included), from outside. Every pair of results must be identical
   apart from the timing fields; the rig fails otherwise.
2. *Runner speed, one process.* The first 20 of those worlds with ``--jobs 1``: simulated
   seconds per wall-clock second of one core (× real time). With ``--before REV`` the same runs
   are made, alternately, with the tree of that commit (``git archive``), which measures what a
   change to the runner costs.
3. *Clearance bookkeeping.* What the runner adds per control step for the clearance
   distribution (one sample kept, percentiles at the end), timed alone, against the measured
   time of a step.

Results go to ``results.json`` and the markdown section ``scale.md`` that ``make bench-docs``
puts into docs/benchmarks.md. The machine is shared: the load average before and after is
written down with the figures.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
import timeit
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
SPEED_WORLDS = 20
TIMING_KEYS = {"wall_time_s", "planner_step_ms_p50", "planner_step_ms_p99", "speed_factor",
               "elapsed_s", "created_utc", "jobs", "cluster", "load_average_1min"}


def _strip_timing(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _strip_timing(v) for k, v in value.items() if k not in TIMING_KEYS}
    if isinstance(value, list):
        return [_strip_timing(v) for v in value]
    return value


def _bench(args: list[str], pythonpath: Path | None = None) -> tuple[float, float]:
    """Run ``rover-iba-bench`` with these arguments: its wall time from outside, and the CPU
    time (user + system) of it and every process under it (workers, nanny, scheduler)."""
    env = dict(os.environ)
    if pythonpath is not None:
        env["PYTHONPATH"] = str(pythonpath)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    started = time.perf_counter()
    subprocess.run([sys.executable, "-m", "rover_iba.bench.cli", *args], check=True, env=env,
                   cwd=pythonpath or ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - started
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def _load() -> str:
    one, five, _ = os.getloadavg()
    return f"{one:.2f} (1 min), {five:.2f} (5 min)"


def cluster_against_pool(worlds: Path, out: Path, jobs: int, repeats: int) -> dict[str, Any]:
    base = ["run", "--worlds", str(worlds), "--algorithms", "iba", "--vehicle",
            str(ROOT / "configs/rover.toml"), "--sensors", str(ROOT / "configs/sensors/lidar72.toml")]
    modes = {"jobs": ["--jobs", str(jobs)], "cluster": ["--cluster", f"local:{jobs}"]}
    walls: dict[str, list[float]] = {m: [] for m in modes}
    cpu: dict[str, list[float]] = {m: [] for m in modes}
    work: dict[str, list[float]] = {m: [] for m in modes}   # the episodes' own wall time, summed
    reference: Any = None
    for rep in range(repeats):
        order = list(modes) if rep % 2 == 0 else list(reversed(modes))
        for mode in order:
            result = out / f"{mode}-{rep}.json"
            wall, used = _bench([*base, *modes[mode], "--json", str(result)])
            walls[mode].append(wall)
            cpu[mode].append(used)
            full = json.loads(result.read_text(encoding="utf-8"))
            work[mode].append(sum(r["wall_time_s"] for r in full["runs"]))
            doc = _strip_timing(full)
            if reference is None:
                reference = doc
            elif doc != reference:
                raise SystemExit(f"bench_scale: {result} differs from the first run's results")
            print(f"{mode} #{rep}: {wall:.1f} s wall, {used:.1f} s CPU", file=sys.stderr)
    runs = len(reference["runs"])
    return {"jobs": jobs, "repeats": repeats, "runs": runs, "wall_s": walls, "cpu_s": cpu,
            "episode_s": work, "identical_results": True}


def runner_speed(worlds: Path, out: Path, before: str | None, repeats: int) -> dict[str, Any]:
    trees: dict[str, Path | None] = {"this tree": None}
    tmp = None
    if before:
        tmp = tempfile.TemporaryDirectory(prefix="rover-iba-before-")
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", before], check=True,
                                 capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", tmp.name], input=archive, check=True)
        trees = {f"commit {before}": Path(tmp.name), "this tree": None}
    speeds: dict[str, list[float]] = {name: [] for name in trees}
    cpus: dict[str, list[float]] = {name: [] for name in trees}
    sims: dict[str, list[float]] = {name: [] for name in trees}
    try:
        for rep in range(repeats):
            names = list(trees) if rep % 2 == 0 else list(reversed(trees))
            for name in names:
                result = out / f"speed-{len(speeds[name])}-{name.replace(' ', '_')}.json"
                tree = trees[name]
                _, used = _bench(["run", "--worlds", str(worlds), "--algorithms", "iba", "--jobs", "1",
                                  "--vehicle", str(ROOT / "configs/rover.toml"), "--sensors",
                                  str(ROOT / "configs/sensors/lidar72.toml"), "--json", str(result)],
                                 tree)
                cpus[name].append(used)
                doc = json.loads(result.read_text(encoding="utf-8"))
                (group,) = doc["summary"]["groups"]
                speeds[name].append(group["sim_time_s"] / group["wall_time_s"])
                sims[name].append(group["sim_time_s"])
                print(f"speed, {name}: {speeds[name][-1]:.0f}x real time", file=sys.stderr)
    finally:
        if tmp is not None:
            tmp.cleanup()
    return {"worlds": len(list(worlds.glob("*.toml"))), "speed_x_real_time": speeds, "cpu_s": cpus,
            "sim_s": sims}


def clearance_cost(step_ms: float, steps: int = 5000) -> dict[str, float]:
    """The runner's clearance bookkeeping alone: one sample kept per step, percentiles at the end."""
    samples = list(np.random.default_rng(0).random(steps))

    def bookkeeping() -> None:
        kept = [samples[0]]
        for s in samples:
            kept.append(s - 0.3)
        gaps = np.maximum(np.array(kept, dtype=np.float64), 0.0)
        np.percentile(gaps, (5.0, 50.0), method="lower")
        float(gaps.min())

    runs = 20
    per_step_us = min(timeit.repeat(bookkeeping, number=runs, repeat=5)) / runs / steps * 1e6
    return {"per_step_us": per_step_us, "step_ms": step_ms,
            "fraction_of_step": per_step_us / (step_ms * 1e3)}


def markdown(scale: dict[str, Any], speed: dict[str, Any], cost: dict[str, float],
             n_worlds: int, seed: int, load_before: str, load_after: str) -> str:
    jobs = scale["jobs"]
    w_jobs, w_cluster = scale["wall_s"]["jobs"], scale["wall_s"]["cluster"]
    mean_jobs, mean_cluster = float(np.mean(w_jobs)), float(np.mean(w_cluster))
    over = mean_cluster / mean_jobs - 1.0
    lines = [
        "## Scale: Dask cluster against the process pool", "",
        f"`python -m sitl.rigs.bench_scale` (`make bench-scale`) on this machine"
        f" ({platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}),"
        f" shared with other work: load average {load_before} before, {load_after} after."
        f" IBA with the lidar on {n_worlds} fresh generated worlds (seed {seed}), {scale['runs']}"
        f" runs and {n_worlds} shortest-path references per command; wall time of the whole"
        " command from outside, start-up included; the two modes alternate.", "",
    ]
    rows = [[f"`--jobs {jobs}`", *[f"{w:.1f}" for w in w_jobs], f"{mean_jobs:.1f}", "–"],
            [f"`--cluster local:{jobs}`", *[f"{w:.1f}" for w in w_cluster], f"{mean_cluster:.1f}",
             f"{over:+.1%}"]]
    header = ["mode", *[f"run {i + 1} (s)" for i in range(len(w_jobs))], "mean (s)",
              "against --jobs"]
    lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    verdict = "within" if over <= 0.10 else "outside"
    lines += ["", f"Target: `--cluster local:{jobs}` within 10 % of `--jobs {jobs}`: {verdict}"
              f" ({over:+.1%}). The results of every run were identical apart from the timing"
              " fields.", ""]
    cpu = scale.get("cpu_s")
    if cpu:
        mean_cpu = {m: float(np.mean(cpu[m])) for m in ("jobs", "cluster")}
        lines += [f"CPU time of each command and every process under it (user + system): `--jobs`"
                  f" {', '.join(f'{c:.0f}' for c in cpu['jobs'])} s, `--cluster`"
                  f" {', '.join(f'{c:.0f}' for c in cpu['cluster'])} s, mean"
                  f" {mean_cpu['cluster'] / mean_cpu['jobs'] - 1.0:+.1%} for the cluster. Other"
                  " sessions' load changes wall time from run to run far more than it changes CPU"
                  " time, so this is the steadier comparison on a shared machine: on an idle one,"
                  f" wall time is about the CPU time over {jobs} plus the start-up.", ""]
    episode = scale.get("episode_s")
    if episode:
        # The load other work puts on the machine changes from run to run; how much of the
        # command's wall time the workers spent inside episodes is much less sensitive to it.
        eff = {m: [e / (w * jobs) for e, w in zip(episode[m], scale["wall_s"][m], strict=True)]
               for m in ("jobs", "cluster")}
        per_run = {m: float(np.mean(episode[m])) / scale["runs"] for m in ("jobs", "cluster")}
        lines += [f"Where the time goes: the episodes' own wall time, summed over runs, over"
                  f" {jobs} × the command's wall time (1.0 = every worker inside an episode from"
                  f" start to end): `--jobs` {', '.join(f'{e:.3f}' for e in eff['jobs'])};"
                  f" `--cluster` {', '.join(f'{e:.3f}' for e in eff['cluster'])}. Mean wall time"
                  f" of one episode: {per_run['jobs']:.2f} s in the pool, {per_run['cluster']:.2f} s"
                  " on the Dask workers (both include the wait for a core while other work runs).",
                  ""]
    lines += ["### Runner speed, one process", "",
              f"The first {speed['worlds']} of those worlds, IBA, lidar72, `--jobs 1`: simulated"
              " seconds per wall-clock second of one core, each measurement a separate command,"
              " alternating. Target: at least 200× real time per core.", ""]
    lines += ["| tree | × real time (wall), each run | mean | CPU s of the command, each run |"
              " simulated s per CPU s |", "|---|---|---|---|---|"]
    means, cpu_means = {}, {}
    for name, values in speed["speed_x_real_time"].items():
        means[name] = float(np.mean(values))
        used = speed.get("cpu_s", {}).get(name, [])
        sims = speed.get("sim_s", {}).get(name, [])
        cpu_means[name] = float(np.mean(used)) if used else float("nan")
        per_cpu = (", ".join(f"{s / c:.0f}" for s, c in zip(sims, used, strict=True))
                   if sims and len(sims) == len(used) else "–")
        lines.append(f"| {name} | {', '.join(f'{v:.0f}' for v in values)} | {means[name]:.0f} |"
                     f" {', '.join(f'{c:.1f}' for c in used)} | {per_cpu} |")
    if len(means) == 2:
        (before_name, before), (_, after) = sorted(means.items(), key=lambda kv: kv[0] == "this tree")
        (_, cpu_before), (_, cpu_after) = sorted(cpu_means.items(), key=lambda kv: kv[0] == "this tree")
        lines += ["", f"This tree against {before_name}: speed {after / before - 1.0:+.1%}, CPU time"
                  f" {cpu_after / cpu_before - 1.0:+.1%} (the command's CPU time includes start-up and"
                  " the shortest-path references, the same work in both). While other sessions load"
                  " the machine the wall-clock figure mostly measures them; simulated seconds per"
                  " CPU second of the whole command (start-up and shortest paths included, so a"
                  " lower bound on the runner's own speed) does not wait for a core."]
    lines += ["", "### Clearance bookkeeping", "",
              f"Keeping one clearance sample per step and taking its percentiles at the end costs"
              f" {cost['per_step_us']:.2f} µs per step (timed alone), against a measured planner"
              f" and simulation step of {cost['step_ms']:.2f} ms: {cost['fraction_of_step']:.3%}"
              " of the step. The clearance itself costs nothing extra: the kinematics measures it"
              " at every pose to detect contact.", ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sitl.rigs.bench_scale", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("out/bench-scale"))
    parser.add_argument("--worlds", type=int, default=100, help="generated worlds (default 100)")
    parser.add_argument("--seed", type=int, default=2027, help="their seed (default 2027)")
    parser.add_argument("--jobs", type=int, default=2, help="processes / local workers (default 2)")
    parser.add_argument("--repeats", type=int, default=2, help="runs of each mode (default 2)")
    parser.add_argument("--before", metavar="REV", help="also measure the runner of this commit")
    parser.add_argument("--markdown-only", action="store_true",
                        help="only rewrite scale.md from the results.json of an earlier run")
    args = parser.parse_args(argv)
    out: Path = args.out.resolve()  # the earlier commit's tree runs in another directory
    if args.markdown_only:
        saved = json.loads((out / "results.json").read_text(encoding="utf-8"))
        speed_doc = saved["runner_speed"]
        if "sim_s" not in speed_doc:  # written before the rig kept it: from the run files
            speed_doc["sim_s"] = {}
            for name, runs in speed_doc["speed_x_real_time"].items():
                files = [out / f"speed-{i}-{name.replace(' ', '_')}.json" for i in range(len(runs))]
                speed_doc["sim_s"][name] = [
                    json.loads(f.read_text(encoding="utf-8"))["summary"]["groups"][0]["sim_time_s"]
                    for f in files]
        text = markdown(saved["scale"], saved["runner_speed"], saved["clearance_cost"],
                        saved["worlds"], saved["seed"], saved["load_before"], saved["load_after"])
        (out / "scale.md").write_text(text, encoding="utf-8")
        print(text)
        return 0
    out.mkdir(parents=True, exist_ok=True)
    worlds, speed_worlds = out / "worlds", out / "speed-worlds"
    load_before = _load()
    _ = _bench(["generate", "--count", str(args.worlds), "--seed", str(args.seed), "--out", str(worlds)])
    speed_worlds.mkdir(exist_ok=True)
    for path in sorted(worlds.glob("*.toml"), key=lambda p: int(p.stem.rsplit("-", 1)[-1]))[:SPEED_WORLDS]:
        (speed_worlds / path.name).write_text(path.read_text(encoding="utf-8"), encoding="utf-8")
    scale = cluster_against_pool(worlds, out, args.jobs, args.repeats)
    speed = runner_speed(speed_worlds, out, args.before, args.repeats)
    step_doc = json.loads((out / "speed-0-this_tree.json").read_text(encoding="utf-8"))
    step_s = [r["wall_time_s"] / r["steps"] for r in step_doc["runs"] if r["steps"]]
    cost = clearance_cost(1e3 * float(np.mean(step_s)))
    load_after = _load()
    doc = {"scale": scale, "runner_speed": speed, "clearance_cost": cost, "worlds": args.worlds,
           "seed": args.seed, "load_before": load_before, "load_after": load_after}
    (out / "results.json").write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
    text = markdown(scale, speed, cost, args.worlds, args.seed, load_before, load_after)
    (out / "scale.md").write_text(text, encoding="utf-8")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
