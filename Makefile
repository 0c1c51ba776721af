# swerve: the two commands a newcomer runs are `make run` and `make test`.
# Both install from the committed locks in requirements/ (hash-checked, no
# dependency resolution at install time); `make lock` refreshes them on purpose
# and `make test-latest` runs the suite against the newest releases instead.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
ARGS   ?=
# The runtime and development environments share one venv: dev.lock is a
# superset of runtime.lock at the same versions (make lock constrains it so).
RUN_STAMP := $(VENV)/.run-stamp
DEV_STAMP := $(VENV)/.dev-stamp
PIP := $(BIN)/python -m pip --disable-pip-version-check
# pip installs only uv (hash-pinned in bootstrap.lock); uv installs the locks,
# hash-checked, in seconds where pip took a minute.
UV := $(BIN)/uv
LOCK_INSTALL := $(UV) pip install --quiet --python $(BIN)/python --require-hashes --no-deps
UV_COMPILE := $(UV) pip compile --quiet --generate-hashes --universal \
	--python-version 3.11 --fork-strategy fewest --custom-compile-command 'make lock'
STRESS_ARGS ?= tests/integration tests/interop

.PHONY: run kernels test unit integration test-stress test-latest lock lint typecheck imports bench bench-peers bench-emulator bench-faultproxy bench-instructions paper compare cell soak faults fuzz clean help

help:
	@echo "make run             set up .venv and run the main job: emulator, feed and"
	@echo "                     controller on loopback, test case 2 in mode I (ARGS=... for more)"
	@echo "make test            set up .venv and run lint, types, import contracts, tests"
	@echo "make unit            the unit tests (on every core) with protocol's coverage gate"
	@echo "make integration     the integration and interop tests (real processes on loopback)"
	@echo "make test-stress     the integration tests with a CPU hog on every core beside them"
	@echo "make test-latest     the whole suite against the newest releases (in .venv-latest)"
	@echo "make kernels         compile the safety layer's kernels (JIT cache and ahead of time)"
	@echo "make lock            refresh requirements/*.lock to the newest releases pyproject admits"
	@echo "make bench           controller loop over 60 s and step cost vs obstacle count (JSON)"
	@echo "make bench-peers     swerve, pink and mink on one scenario in one run (pink and"
	@echo "                     mink in .venv-peers): bench-results/peers.json"
	@echo "make bench-emulator  emulator output period, overruns, input latency (JSON)"
	@echo "make bench-faultproxy the fault proxy's own latency: pings through it, faults off"
	@echo "make bench-instructions  instructions per cycle under valgrind (no VM noise; JSON)"
	@echo "make paper           reproduce the paper's Table 2 (ideal vs networked, 3 cases x 3 modes)"
	@echo "make compare         every strategy on the comparison scenarios, networked:"
	@echo "                     runs/compare/latest/compare.{json,md} and plots"
	@echo "make cell            two arms in one cell (two emulators, two controllers, one feed):"
	@echo "                     runs/cell/latest/summary.json"
	@echo "make soak            full loop on moving obstacles for 10 min (ARGS=\"--duration 60\") with"
	@echo "                     a stall probe: runs/soak/latest/summary.json"
	@echo "make faults          fault matrix (delay, jitter, loss, stalls) between controller and"
	@echo "                     emulator through deploy.faultproxy: runs/faults/latest/faults.md"
	@echo "make fuzz            coverage-guided fuzzing (atheris), FUZZ_SECONDS=60 per target"
	@echo "make clean           remove .venv and caches"

$(RUN_STAMP): requirements/bootstrap.lock requirements/runtime.lock pyproject.toml
	@$(PYTHON) -c 'import sys; assert sys.version_info >= (3, 11), "swerve needs Python >= 3.11, found " + sys.version'
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(PIP) install --quiet --require-hashes --no-deps -r requirements/bootstrap.lock
	$(LOCK_INSTALL) -r requirements/runtime.lock
	$(UV) pip install --quiet --python $(BIN)/python --no-deps --no-build-isolation -e .
	$(PIP) check
	touch $(RUN_STAMP)

# The safety layer's kernels compiled here, not in the first controller that
# starts: numba's JIT cache and the ahead-of-time build the controller loads
# without importing numba (controller/native.py). A no-op (about 0.3 s) while
# the build matches the sources and packages; it rebuilds after an edit.
kernels: $(RUN_STAMP)
	$(BIN)/python -m controller.native_build

$(DEV_STAMP): requirements/dev.lock $(RUN_STAMP)
	$(LOCK_INSTALL) -r requirements/dev.lock
	$(PIP) check
	touch $(DEV_STAMP)

run: kernels
	$(BIN)/python -m deploy $(ARGS)

lint: $(DEV_STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

typecheck: $(DEV_STAMP)
	$(BIN)/mypy

imports: $(DEV_STAMP)
	$(BIN)/lint-imports

# Unit tests are CPU-bound and independent: one xdist worker per core, work
# stealing to even out the long property tests. protocol's branch-coverage gate
# is carried by protocol's own unit tests alone (h11's rule: the codec is proven
# by its own tests, not by code that happens to exercise it); tracing the rest
# too would add half again to their time for nothing the gate counts.
JOBS ?= auto
unit: $(DEV_STAMP) kernels
	$(BIN)/python -m pytest -n $(JOBS) --dist worksteal tests/unit --ignore=tests/unit/protocol $(ARGS)
	$(BIN)/python -m pytest -n $(JOBS) --dist worksteal --cov --cov-report=term --cov-fail-under=95 tests/unit/protocol $(ARGS)

# Integration and interop tests start real processes on loopback and measure
# rates and latencies: one at a time, so they do not load each other.
integration: $(DEV_STAMP) kernels
	$(BIN)/python -m pytest --durations=15 tests/integration tests/interop $(ARGS)

# Serial on purpose: the unit tests beside the integration tests (at nice 19)
# took make test from 9 min 16 s to 6 min 25 s, but both clean-clone runs so
# went red (a test client stalled past the 10 ms watchdog; ur_rtde's control
# stream lagging its receive stream): docs/testing.md.
test: lint typecheck imports unit integration

# The timing-dependent tests with a CPU hog on every core beside them.
test-stress: $(DEV_STAMP) kernels
	$(BIN)/python -m pytest --cpu-hog $(STRESS_ARGS) $(ARGS)

# The whole suite against the newest releases pyproject.toml admits, in its own
# venv: a breaking release shows up here before `make lock` takes it in.
LATEST := .venv-latest
test-latest:
	rm -rf $(LATEST)
	$(PYTHON) -m venv $(LATEST)
	$(LATEST)/bin/python -m pip install --quiet --disable-pip-version-check --upgrade pip setuptools
	$(LATEST)/bin/python -m pip install --quiet --disable-pip-version-check --upgrade --upgrade-strategy eager -e '.[dev]'
	$(LATEST)/bin/python -m pip list --format=freeze --exclude-editable
	touch $(LATEST)/.run-stamp $(LATEST)/.dev-stamp
	$(MAKE) test VENV=$(LATEST)

# Refresh every lock to the newest releases pyproject.toml admits. dev.lock is
# resolved first; runtime.lock and fuzz.lock are constrained to its versions.
lock: $(DEV_STAMP)
	$(UV_COMPILE) --upgrade pyproject.toml requirements/build.in --extra dev -o requirements/dev.lock
	$(UV_COMPILE) --upgrade pyproject.toml requirements/build.in -c requirements/dev.lock -o requirements/runtime.lock
	$(UV_COMPILE) --upgrade pyproject.toml requirements/build.in --extra dev --extra fuzz -c requirements/dev.lock -o requirements/fuzz.lock
	$(UV_COMPILE) requirements/bootstrap.in -c requirements/dev.lock -o requirements/bootstrap.lock
	$(UV_COMPILE) --upgrade requirements/peers.in -o requirements/peers.lock

bench: $(DEV_STAMP) kernels
	$(BIN)/python tests/bench/bench_controller.py $(ARGS)

# The peer benchmark (docs/performance.md, "Against pink and mink"): pink and
# mink in a venv of their own, from their own hash-checked lock, never in
# swerve's dependencies.
PEERS := .venv-peers
PEERS_STAMP := $(PEERS)/.stamp
$(PEERS_STAMP): requirements/peers.lock $(RUN_STAMP)
	test -x $(PEERS)/bin/python || $(PYTHON) -m venv $(PEERS)
	$(UV) pip install --quiet --python $(PEERS)/bin/python --require-hashes --no-deps -r requirements/peers.lock
	$(PEERS)/bin/python -m pip --disable-pip-version-check check
	touch $(PEERS_STAMP)

bench-peers: $(DEV_STAMP) kernels $(PEERS_STAMP)
	$(BIN)/python tests/bench/bench_peers.py --peer-python $(PEERS)/bin/python $(ARGS)

# Instructions per cycle under valgrind's callgrind: the step's cost, counted
# without the VM's noise (docs/performance.md, "Counted in instructions").
bench-instructions: $(DEV_STAMP) kernels
	$(BIN)/python tests/bench/bench_instructions.py $(ARGS)

paper: kernels
	$(BIN)/python -m deploy.paper $(ARGS)

bench-emulator: $(DEV_STAMP)
	$(BIN)/python tests/bench/bench_emulator.py $(ARGS)

bench-faultproxy: $(DEV_STAMP)
	$(BIN)/python tests/bench/bench_faultproxy.py $(ARGS)

# The whole comparison: every strategy, layer on and off, Modes I-III, three
# repetitions (hours: ARGS='--modes I --repeats 1' for a quick one; a stopped
# one goes on with ARGS='--out DIR --resume')
COMPARE_ARGS ?= --modes I,II,III --safety both --repeats 3
compare: kernels
	$(BIN)/python -m deploy.compare $(COMPARE_ARGS) $(ARGS)

cell: kernels
	$(BIN)/python -m deploy.cell $(ARGS)

soak: kernels
	$(BIN)/python -m deploy.soak $(ARGS)

faults: kernels
	$(BIN)/python -m deploy.faults $(ARGS)

FUZZ_SECONDS ?= 60
fuzz: $(DEV_STAMP)
	$(LOCK_INSTALL) -r requirements/fuzz.lock
	$(BIN)/python tests/fuzz/run.py --seconds $(FUZZ_SECONDS) $(ARGS)

clean:
	rm -f controller/_kernels_native*
	rm -rf $(VENV) $(LATEST) .mypy_cache .ruff_cache .pytest_cache .hypothesis .coverage
