# Two commands on a fresh machine: `make demo` and `make test`.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: bytecode demo test lint typecheck unit calibration conformance bench arducopter-mission clean

$(STAMP): pyproject.toml setup.py sitl/_kernel.c
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	$(BIN)/python -m sitl.kernel_status
	touch $(STAMP)

# The project's own bytecode, brought up to date before it runs. An editable install compiles
# none, and where PYTHONDONTWRITEBYTECODE is set (this project's CI machines) every process would
# compile every module it imports again (the SITL's first heartbeat 0.56-0.65 s instead of
# 0.43-0.49). Python checks each file against its source: a stale one is never used. The
# compiled loops are checked the same way: a build removed or older than sitl/_kernel.c is
# rebuilt (the install's stamp does not see it go).
bytecode: $(STAMP)
	@$(BIN)/python -m sitl.kernel_status > /dev/null 2>&1 || { \
		echo "sitl/_kernel.c: its build is missing or older than it: rebuilding"; \
		$(BIN)/python setup.py -q build_ext --inplace > /dev/null 2>&1; \
		$(BIN)/python -m sitl.kernel_status; }
	$(BIN)/python -m compileall -q avalanche companion sitl benchmarks

demo: bytecode
	$(BIN)/python -m companion sim

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

typecheck: $(STAMP)
	$(BIN)/mypy

unit: bytecode
	$(BIN)/python -m pytest -n 2 --dist loadgroup tests

test: lint typecheck unit

# The stated uncertainty against 2,000 simulated victims (issue 8's calibration; about 5 minutes).
calibration: $(STAMP)
	CALIBRATION_VICTIMS=2000 $(BIN)/python -m pytest tests/companion/test_calibration.py

# The bundled SITL against ArduPilot's ArduCopter 4.6.3 SITL, every scripted command side by side
# (issue 8's conformance table; about 4 minutes; needs ../shared/ardupilot or ARDUCOPTER_SITL).
conformance: $(STAMP)
	$(BIN)/python -m benchmarks.bench_conformance

bench: bytecode
	$(BIN)/python -m benchmarks

# Whole searches by `companion fly` on ArduPilot's ArduCopter 4.6.3 SITL with the attached
# receiver, beside the bundled SITL on the same worlds, as written and with ArduCopter SITL's
# senses (issue 8's acceptance; about 5 minutes). Needs the binary (../shared/ardupilot/arducopter
# or $$ARDUCOPTER_SITL) and root for a loopback-only network namespace. Timing-sensitive (the
# binary runs free at 5x), so not in `make test`: ARDUCOPTER_MISSION=1 runs its pytest there.
# MISSION_WORLDS=small,default,ideal adds the ideal profile.
MISSION_WORLDS ?= small,default
arducopter-mission: $(STAMP)
	$(BIN)/python -m tests.conformance.arducopter_mission --worlds $(MISSION_WORLDS)

clean:
	rm -rf $(VENV) runs .mypy_cache .ruff_cache .pytest_cache
