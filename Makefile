# Two commands do all the set-up on a fresh machine: `make run` and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
FMU_DIR := build/fmus
FMU3_DIR := build/fmus3
OUT ?= out
# bytecode caches would be bundled into the FMUs by the next build
export PYTHONDONTWRITEBYTECODE := 1

.PHONY: all install fmus fmus3 run test fuzz cofmupy bench docs clean

all: fmus

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet --no-compile -e '.[test]'
	@# the bytecode of the installed packages on every core (pip compiles one file at a time:
	@# 24 s of a fresh clone's set-up, 12 s like this on 2 cores)
	$(BIN)/python -m compileall -q -j 0 $(VENV)/lib > /dev/null
	touch $@

install: $(STAMP)

# every FMU: the plant side (fmus/fmu_*.py) and one per part of each law in the controller
# registry; only what changed is rebuilt (fmus/build.py)
fmus: $(STAMP)
	@$(BIN)/python -m fmus.build --out $(FMU_DIR)

# the same models as FMI 3.0 FMUs (pythonfmu3), from the same scripts and adapters; a target of
# its own so that `make run` and the FMI 2.0 users do not need them (docs/INTEROP.md, FMI 3.0)
fmus3: $(STAMP)
	@$(BIN)/python -m fmus.build --fmi 3 --out $(FMU3_DIR)

# the main job: Case II with the paper's controller, results and plot in $(OUT)/case2_ndob
run: fmus
	$(BIN)/teleop run --case 2 --controller ndob --out $(OUT)/case2_ndob

# in parallel, one worker per core (pytest-xdist); runs several tests need are computed once per
# session (tests/conftest.py: once, paper_runs, built_fmu)
test: fmus fmus3
	$(BIN)/python -m pytest -q -n auto --durations=15 -m "not cofmupy" tests

# CoFmuPy runs the exported Case II (tests/test_cofmupy.py); it pins fmpy and pythonfmu versions
# of its own, so it gets an environment of its own
COFMUPY_VENV := .venv-cofmupy
$(COFMUPY_VENV)/.installed:
	$(PYTHON) -m venv $(COFMUPY_VENV)
	$(COFMUPY_VENV)/bin/pip install --quiet cofmupy==1.0.0
	touch $@

cofmupy: fmus fmus3 $(COFMUPY_VENV)/.installed
	TELEOP_COFMUPY_PYTHON=$(COFMUPY_VENV)/bin/python $(BIN)/python -m pytest -q -s -m cofmupy tests/test_cofmupy.py

# random FMI call sequences against every FMU of both builds, each in a child process: a crash,
# a hang or an OK answer with non-finite outputs is a finding (tests/fmi_fuzz.py; make test runs
# a few per FMU); the findings with the calls that led to them in $(OUT)/fuzz.json
FUZZ_SEQUENCES ?= 200
fuzz: fmus fmus3
	@mkdir -p $(OUT)
	$(BIN)/python -I tests/fmi_fuzz.py $(FMU_DIR)/*.fmu $(FMU3_DIR)/*.fmu --sequences $(FUZZ_SEQUENCES) --json $(OUT)/fuzz.json

bench: fmus
	$(BIN)/python -m benchmarks.run --out $(OUT)/bench

# regenerate docs/FMUS.md (the FMUs' variables) from the built FMUs
docs: fmus
	$(BIN)/python -m tools.fmu_docs

clean:
	rm -rf build $(OUT) .pytest_cache
