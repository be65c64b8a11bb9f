# rover-iba: set-up, demo, tests and benchmarks. Needs only Python 3.11+ and make; everything
# else is installed into .venv from the package index.
#
#   make demo        the SITL on the paper's scene with rover-iba driving it over UDP, then the
#                    same scene offline with all seven planners -> out/demo/
#   make fleet-demo  an MQTT broker, three SITL rovers and three services; goals sent through
#                    the broker with rover-iba-fleet, the fleet table until all arrive, and the
#                    live fleet map in the browser (its URL and a login are printed)
#   make test        unit, property and end-to-end tests, then ruff and mypy --strict
#   make test-rest   the planner and end-to-end cases beyond make test's 15 minutes (.ci/run runs them too)
#   make ardupilot-e2e  the service against ArduPilot's own SITL alone (needs ARDUPILOT_ROVER_SITL)
#   make px4-e2e     the service against PX4's own SIH rover alone (needs PX4_SITL or ../shared/px4)
#   make known-misses  the measured misses make test skips for time, run as xfail
#   make bench       the full suite: every world, algorithm and sensor layout -> out/bench/
#   make bench-gen   IBA and DistBug on 200 generated worlds, both layouts -> out/bench-gen/
#   make bench-noise the suite with 2 % range noise and 2 % dropouts -> out/bench-noise/
#   make bench-timing IBA alone on the suite, one process, for step times -> out/bench-timing/
#   make bench-sitl  SITL CPU and clock drift; service latency, CPU, memory -> out/bench-sitl/
#   make bench-map   the fleet map with 10 fake rovers: broker-to-screen latency, server CPU and
#                    memory, in headless Chromium -> out/fleet-map-bench/
#   make bench-scale --cluster local:2 against --jobs 2 on 100 generated worlds, the runner's
#                    speed on one core (BEFORE=REV: against that commit) -> out/bench-scale/
#   make bench-car   every planner on the car (configs/rover-car.toml), lidar72, and the
#                    Reeds-Shepp reference paths (OMPL, the car extra) -> out/bench-car/
#   make bench-ardupilot  rover-iba, BendyRuler and simple avoidance on ArduPilot's SITL -> out/ardupilot-h2h/
#   make bench-three-way  iba offline, on the bundled SITL and on ArduPilot's, world by world -> out/three-way/
#   make bench-sensitivity  iba on every public world from six starts 1 mm or 0.5 mrad apart, and with
#                           its yaw 1-2 deg off the truth -> out/sensitivity/
#   make bench-docs  regenerate docs/benchmarks.md from all of the above (runs what is missing)
#                    and the sections measured by hand in docs/measured/

PYTHON ?= python3
VENV ?= .venv
JOBS ?=
BIN := $(VENV)/bin
PY := $(BIN)/python
BENCH := $(BIN)/rover-iba-bench
STAMP := $(VENV)/.installed-stamp
ALGORITHMS := bug1,bug2,distbug,tangentbug,iba,iba-paper,distbug-paper
CAR_ALGORITHMS ?= $(ALGORITHMS)
LAYOUTS := configs/sensors/lidar72.toml,configs/sensors/ardupilot8.toml
BENCH_OUT := out/bench
JOBS_ARG := $(if $(JOBS),--jobs $(JOBS))
BEFORE ?=

.PHONY: help venv demo fleet-demo test test-rest ardupilot-e2e px4-e2e lint bench bench-gen bench-noise bench-timing bench-sitl bench-map bench-scale bench-car bench-ardupilot bench-three-way bench-sensitivity bench-docs known-misses clean distclean

help:
	@sed -n 's/^#   //p' Makefile

venv: $(STAMP)

# Re-installs only when pyproject.toml changes (or the venv is missing).
$(STAMP): pyproject.toml
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else \
	  "rover-iba needs Python 3.11 or newer, found " + sys.version.split()[0] + \
	  "; try: make PYTHON=python3.11")'
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev,plot,mavsdk,gcs,mqtt,web,cluster,car]'
	@touch $@

demo: venv
	$(PY) -m sitl.rigs.demo --world configs/worlds/paper.toml --speedup 10 --out out/demo
	@echo
	@echo "The same scene offline, all seven planners:"
	$(BENCH) run --worlds configs/worlds/paper.toml --algorithms $(ALGORITHMS) \
	  --vehicle configs/rover.toml --sensors configs/sensors/lidar72.toml $(JOBS_ARG) \
	  --json out/demo/results.json --trajectories out/demo/traj --plots out/demo/plots \
	  --summary out/demo/summary.md
	@echo
	@cat out/demo/summary.md
	@echo "Figures: out/demo/live_run.png (the MAVLink run), out/demo/plots/paper__lidar72__paths.png"

fleet-demo: venv
	$(PY) -m sitl.rigs.fleet_demo --speedup 5 --out out/fleet-demo

# The unit, property and planner layers run on both cores; the end-to-end layer (real processes
# on loopback, whose timing is part of what is tested) runs after them, two tests at a time: each
# test's speed-up is measured when it starts and shares the machine with the other worker's
# (tests/timing.py), and every run checks the real-time factor it got.
E2E_TESTS := $(sort $(wildcard tests/test_*e2e.py)) tests/test_sitl_mavsdk.py tests/test_sitl_mavproxy.py

# ArduPilot's own SITL (ARDUPILOT_ROVER_SITL; docs/ardupilot.md): the genuine layer alone
ardupilot-e2e: venv
	ROVER_IBA_KNOWN_MISSES=1 $(PY) -m pytest -q tests/test_ardupilot_e2e.py

px4-e2e: venv
	$(PY) -m pytest -q tests/test_px4_e2e.py

# The measured misses make test skips for time (tests/known_misses.py), run as xfail: they pass
# when the planner or the service has got better
known-misses: venv
	ROVER_IBA_KNOWN_MISSES=1 $(PY) -m pytest -q -rxXs -m known_miss tests/

test: venv
	$(PY) -m pytest -q -n 2 --dist worksteal --durations=12 -m "not beyond_budget" $(addprefix --ignore=,$(E2E_TESTS)) tests/
	$(PY) -m pytest -q -n 2 --dist worksteal --durations=12 -m "not beyond_budget" $(E2E_TESTS)
	@$(MAKE) --no-print-directory lint

# The cases beyond make test's 15 minutes (marked beyond_budget: the other half of the other
# planners' and the paper's DistBug's matrices, IBA with 8 sectors on every other world, a
# property test, most of the genuine outcome matrix and ArduPilot's car on slalom, the fidelity
# re-recording, the bundled SITL's second batch and its car); .ci/run runs them after make test
test-rest: venv
	$(PY) -m pytest -q -n 2 --dist worksteal -m beyond_budget $(addprefix --ignore=,$(E2E_TESTS)) tests/
	$(PY) -m pytest -q -n 2 --dist worksteal -m beyond_budget $(E2E_TESTS)

lint: venv
	$(BIN)/ruff check rover_iba sitl tests
	$(BIN)/mypy --strict rover_iba sitl

bench: venv
	$(BENCH) run --worlds configs/worlds --algorithms $(ALGORITHMS) --sensors $(LAYOUTS) \
	  --vehicle configs/rover.toml $(JOBS_ARG) --json $(BENCH_OUT)/results.json \
	  --trajectories $(BENCH_OUT)/traj --plots $(BENCH_OUT)/plots \
	  --summary $(BENCH_OUT)/summary.md

bench-gen: venv
	$(BENCH) generate --count 200 --seed 1 --out out/gen
	$(BENCH) run --worlds out/gen --algorithms iba,distbug --sensors $(LAYOUTS) \
	  --vehicle configs/rover.toml $(JOBS_ARG) --json out/bench-gen/results.json \
	  --summary out/bench-gen/summary.md

bench-noise: venv
	$(BENCH) run --worlds configs/worlds --algorithms iba,distbug --sensors $(LAYOUTS) \
	  --noise 0.02 --dropout 0.02 --seed 1 --vehicle configs/rover.toml $(JOBS_ARG) \
	  --json out/bench-noise/results.json --summary out/bench-noise/summary.md

# One process on an otherwise idle machine: the step times and speed are this machine's.
bench-timing: venv
	$(BENCH) run --worlds configs/worlds --algorithms iba --sensors $(LAYOUTS) --jobs 1 \
	  --vehicle configs/rover.toml --json out/bench-timing/results.json \
	  --summary out/bench-timing/summary.md

# The SITL and the service as their own processes, 30 s of wall time per scenario.
bench-sitl: venv
	$(PY) -m sitl.rigs.benchmark --out out/bench-sitl --seconds 30

# The fleet map's server, a real broker and a real browser: 60 s measured after the page is warm.
bench-map: venv
	$(PY) -m sitl.rigs.fleet_map_bench --rovers 10 --state-hz 5 --scan-hz 2 --seconds 60 --out out/fleet-map-bench

# Both modes on the same fresh worlds, alternating; the machine's load is written down with them.
bench-scale: venv
	$(PY) -m sitl.rigs.bench_scale --out out/bench-scale $(if $(BEFORE),--before $(BEFORE))

# A car: the shortest path for a disc as wide as the car is the lower yardstick, OMPL's
# Reeds-Shepp RRT* (10 s a world) the upper one.
bench-car: venv
	$(BENCH) run --worlds configs/worlds --algorithms $(CAR_ALGORITHMS) \
	  --sensors configs/sensors/lidar72.toml --vehicle configs/rover-car.toml $(JOBS_ARG) \
	  --json out/bench-car/results.json --summary out/bench-car/summary.md
	$(PY) -m rover_iba.bench.car_reference --worlds configs/worlds --vehicle configs/rover-car.toml \
	  --budget-s 10 --json out/bench-car/reference.json --results out/bench-car/results.json \
	  --markdown out/bench-car/reference.md

# rover-iba against ArduPilot's BendyRuler and simple avoidance on ArduPilot's own SITL (needs
# ARDUPILOT_ROVER_SITL; sitl/rigs/head_to_head.py) -> out/ardupilot-h2h/
bench-ardupilot: venv
	$(PY) -m sitl.rigs.head_to_head --worlds paper,u-trap,h-shape,rooms,clutter,goal-enclosed \
	  --sensors configs/sensors/lidar72.toml --controllers iba,bendyruler,simple --model rover-skid \
	  --speedup 8 --out out/ardupilot-h2h

# iba offline, on the bundled SITL and on ArduPilot's own, world by world -> out/three-way/
bench-three-way: venv
	$(PY) -m sitl.rigs.three_way --speedup 6 --out out/three-way

bench-sensitivity: venv
	$(PY) -m rover_iba.bench.sensitivity --worlds configs/worlds --sensors $(LAYOUTS) $(JOBS_ARG) \
	  --markdown out/sensitivity/summary.md

bench-docs: venv
	@test -f $(BENCH_OUT)/results.json || $(MAKE) --no-print-directory bench
	@test -f out/bench-gen/results.json || $(MAKE) --no-print-directory bench-gen
	@test -f out/bench-noise/results.json || $(MAKE) --no-print-directory bench-noise
	@test -f out/bench-timing/results.json || $(MAKE) --no-print-directory bench-timing
	@test -f out/bench-sitl/sitl.md || $(MAKE) --no-print-directory bench-sitl
	@test -f out/bench-scale/scale.md || $(MAKE) --no-print-directory bench-scale
	@test -f out/bench-car/reference.md || $(MAKE) --no-print-directory bench-car
	$(BENCH) report --json $(BENCH_OUT)/results.json --plots $(BENCH_OUT)/plots \
	  --extra "200 generated worlds (seed 1)=out/bench-gen/results.json" \
	  --extra "Public suite with 2 % noise and 2 % dropouts=out/bench-noise/results.json" \
	  --extra "Timing: IBA alone, one process=out/bench-timing/results.json" \
	  --extra "Car (Ackermann): configs/rover-car.toml=out/bench-car/results.json" \
	  --section docs/measured/car.md --section out/bench-car/reference.md \
	  --section out/bench-sitl/sitl.md --section out/bench-scale/scale.md \
	  $(if $(wildcard out/ardupilot-h2h/summary.md),--section out/ardupilot-h2h/summary.md) \
	  --section docs/measured/ardupilot-h2h-fresh.md \
	  $(if $(wildcard out/three-way/summary.md),--section out/three-way/summary.md) \
	  --section docs/measured/fresh-worlds-memory.md \
	  --section docs/measured/corner-clearance.md \
	  --section docs/measured/fresh-worlds-sides.md \
	  --section docs/measured/fresh-worlds-circuit-exit.md \
	  --section docs/measured/fresh-worlds-track-rule.md \
	  --section docs/measured/fresh-worlds-lookahead.md \
	  --section docs/measured/fresh-worlds-doorways.md \
	  $(if $(wildcard out/sensitivity/summary.md),--section out/sensitivity/summary.md) \
	  --section docs/measured/start-sensitivity-2026-12-17.md \
	  --section docs/measured/px4.md \
	  --out docs/benchmarks.md --img docs/img

clean:
	rm -rf out build .pytest_cache .mypy_cache .ruff_cache .hypothesis *.egg-info
	find rover_iba sitl tests -name __pycache__ -type d -prune -exec rm -rf {} +

distclean: clean
	rm -rf $(VENV)
