# Two entry points for a fresh machine: `make demo` and `make test`.
# Both create (or update, when pyproject.toml changes) the virtual environment in .venv.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test venv clean clean-kernels safety

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev,cluster]'
	touch $(STAMP)

venv: $(STAMP)

# The editable install leaves the project's modules uncompiled; where bytecode is not
# written (PYTHONDONTWRITEBYTECODE), every process would compile them again at start.
BYTECODE := $(BIN)/python -m compileall -q companion protocol sitl_sim tests

demo: $(STAMP)
	$(BYTECODE)
	$(BIN)/relay-sim run --out runs/demo

# numba compiles each kernel once into its cache (about a minute for a mission's kernels),
# and every later process loads it. A short fast-time mission fills the cache in one
# process first, so that the tests' processes (and both workers) do not each compile the
# same kernels at the same time.
WARM_UP = $(BIN)/relay-sim fast --duration 5 --no-plots --quiet --out $(VENV)/warm-up

# The tests off the real clock run on two workers (whole files per worker, so a module's
# fixtures run once); then the real-clock ones (the `system` mark, tests/conftest.py) run
# one at a time, so no other test's load shifts their cadences and deadlines.
test: $(STAMP)
	$(BIN)/ruff check .
	$(BYTECODE)
	$(WARM_UP)
	$(BIN)/python -m pytest -q --durations=25 -n 2 --dist loadfile -m "not slow and not system"
	$(BIN)/python -m pytest -q --durations=25 -m "system and not slow"

# docs/SAFETY.md: every test that records a figure for it (slow ones too) writes what it
# measured into docs/safety/figures.json, then relay-sim safety-report renders the document
# from its template (and drops the figures the template no longer uses).
SAFETY_TESTS = tests/hardening tests/companion/daemon/test_autopilot_setup.py \
	tests/companion/daemon/test_service.py tests/integration/test_companion_fence.py \
	tests/integration/test_fence_udp.py tests/sitl_sim/test_fast_autopilots.py \
	tests/sitl_sim/test_airspace_missions.py tests/system/test_airspace_run.py \
	tests/system/test_mission_px4.py tests/system/test_peer_loss.py

safety: $(STAMP)
	$(BIN)/python -m pytest -q -m "slow or not slow" $(SAFETY_TESTS) \
		--figures docs/safety/figures.json
	$(BIN)/relay-sim safety-report --prune

# numba's kernel cache (cache=True) is keyed on each kernel's own source file, so it
# misses a change to a kernel in another module that a cached kernel calls (numba issue
# 1833): after editing a kernel, drop them all and let the next run compile afresh.
clean-kernels:
	find companion sitl_sim protocol -name '*.nbi' -delete -o -name '*.nbc' -delete

clean: clean-kernels
	rm -rf $(VENV) build *.egg-info
