# Two commands do all the set-up on a fresh machine: `make run` and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
FMU_DIR := build/fmus
BUNDLE := $(shell find plant controllers fmus/fmisupport -name '*.py')
OUT ?= out
LOG_DIR := build/logs
# bytecode caches would be bundled into the FMUs by the next build
export PYTHONDONTWRITEBYTECODE := 1

# FMU name : script in fmus/
FMUS := MasterPlant:fmu_master_plant SlavePlant:fmu_slave_plant Operator:fmu_operator \
        Environment:fmu_environment ControllerNDOB:fmu_controller_ndob ControllerOCC:fmu_controller_occ \
        ControllerDC:fmu_controller_dc ControllerMSSMC:fmu_controller_mssmc Channel:fmu_channel
FMU_FILES := $(foreach f,$(FMUS),$(FMU_DIR)/$(word 1,$(subst :, ,$(f))).fmu)

.PHONY: all install fmus run test bench readme clean

all: fmus

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test]'
	touch $@

install: $(STAMP)

define fmu_rule
$(FMU_DIR)/$(1).fmu: fmus/$(2).py $(BUNDLE) $(STAMP)
	@mkdir -p $(FMU_DIR) $(LOG_DIR)
	@echo "building $$@"
	@PYTHONPATH=$(CURDIR) $(BIN)/pythonfmu build -f fmus/$(2).py -d $(FMU_DIR) plant controllers fmus/fmisupport > $(LOG_DIR)/$(1).log 2>&1 || { cat $(LOG_DIR)/$(1).log; exit 1; }
endef
$(foreach f,$(FMUS),$(eval $(call fmu_rule,$(word 1,$(subst :, ,$(f))),$(word 2,$(subst :, ,$(f))))))

fmus: $(FMU_FILES)

# the main job: Case II with the paper's controller, results and plot in $(OUT)/case2_ndob
run: fmus
	$(BIN)/teleop run --case 2 --controller ndob --out $(OUT)/case2_ndob

test: fmus
	$(BIN)/python -m pytest -q tests

bench: fmus
	$(BIN)/python -m benchmarks.run --out $(OUT)/bench

# regenerate the FMU variable tables in README.md from the built FMUs
readme: fmus
	$(BIN)/python -m tools.update_readme

clean:
	rm -rf build $(OUT) .pytest_cache
