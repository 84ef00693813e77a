# ctendo: `make demo` runs the whole pipeline on the default phantom; `make test` the tests.
# Each stage's target is a real output file, so make re-runs only what changed.
SHELL := bash
.SHELLFLAGS := -eu -o pipefail -c
.DELETE_ON_ERROR:
.DEFAULT_GOAL := help

PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.stamp-install
CTENDO := $(BIN)/ctendo
SEED ?= 0

.PHONY: help install demo test bench experiment clean

help:
	@echo "make demo        install, run the pipeline on the default phantom into out/demo/"
	@echo "make test        install, run the test suite"
	@echo "make bench       install, run benchmarks/ (figures and ratios)"
	@echo "make experiment  the paper's protocol (5 trials) into out/experiment/"
	@echo "make clean       remove out/ (keeps .venv)"

# ---------------------------------------------------------------- installation (stamped)
# System libraries: open3d needs libusb-1.0 at import time.
$(VENV)/.stamp-system:
	@if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then \
	  echo "installing system library libusb-1.0-0"; \
	  SUDO=""; [ "$$(id -u)" = 0 ] || SUDO=sudo; \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq libusb-1.0-0 >/dev/null; \
	fi
	@mkdir -p $(VENV) && touch $@

# torch is several GB of wheels: installed once per .venv, never again on pyproject edits.
$(VENV)/.stamp-torch: $(VENV)/.stamp-system
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q "torch>=2.2"
	@touch $@

$(STAMP): pyproject.toml $(VENV)/.stamp-torch
	$(BIN)/python -m pip install -q -e '.[test]'
	@touch $@

install: $(STAMP)

# ---------------------------------------------------------------- tests and benchmarks
test: $(STAMP)
	$(BIN)/python -m pytest tests

bench: $(STAMP)
	@for b in benchmarks/bench_*.py; do echo "== $$b"; $(BIN)/python $$b; done

# ---------------------------------------------------------------- the demo pipeline
DEMO := out/demo
PH := $(DEMO)/phantom
SEG := $(DEMO)/segment
PLN := $(DEMO)/plan
REG := $(DEMO)/register
CAL := $(DEMO)/calib
XR := $(DEMO)/xray
RUN := $(DEMO)/run
REP := $(DEMO)/report

$(PH)/phantom.json $(PH)/landmarks.mrk.json $(PH)/truth.npz &: configs/phantom.toml | $(STAMP)
	$(CTENDO) phantom --seed $(SEED) --out-dir $(PH)

$(SEG)/cavity.npz $(SEG)/segment.json &: $(PH)/phantom.json $(PH)/landmarks.mrk.json configs/segment.toml | $(STAMP)
	$(CTENDO) segment-ct $(PH)/ct --landmarks $(PH)/landmarks.mrk.json --out-dir $(SEG)

$(PLN)/path.json: $(SEG)/cavity.npz $(PH)/landmarks.mrk.json configs/plan.toml configs/endoscope.toml | $(STAMP)
	$(CTENDO) plan $(SEG)/cavity.npz --landmarks $(PH)/landmarks.mrk.json --seed $(SEED) --out $@

$(REG)/markers.json: $(PLN)/path.json configs/setup.toml | $(STAMP)
	$(CTENDO) simulate markers --path $(PLN)/path.json --seed $(SEED) --out $@

$(REG)/frames.json: $(REG)/markers.json $(PLN)/path.json | $(STAMP)
	$(CTENDO) register $(REG)/markers.json --path $(PLN)/path.json --out-dir $(REG)

$(CAL)/calib-data.npz: configs/endoscope.toml | $(STAMP)
	$(CTENDO) simulate calib-data --seed $(SEED) --out $@

$(CAL)/calibration.json: $(CAL)/calib-data.npz | $(STAMP)
	$(CTENDO) calibrate $(CAL)/calib-data.npz --out $@

$(CAL)/image-points.json: $(PLN)/path.json configs/setup.toml | $(STAMP)
	$(CTENDO) simulate image-points --path $(PLN)/path.json --seed $(SEED) --out $@

$(CAL)/image_map.json: $(CAL)/image-points.json | $(STAMP)
	$(CTENDO) calibrate image-map $(CAL)/image-points.json --out $@

$(XR)/frames.npz: $(PH)/phantom.json $(PLN)/path.json configs/setup.toml | $(STAMP)
	$(CTENDO) simulate xray --ct $(PH)/ct --path $(PLN)/path.json --n-frames 8 --seed $(SEED) --out-dir $(XR)

$(XR)/tips.json: $(XR)/frames.npz | $(STAMP)
	$(CTENDO) detect-tip $(XR)/frames.npz --out $@ --overlays $(XR)/overlays

$(RUN)/run.npz $(RUN)/run.json &: $(PLN)/path.json $(SEG)/cavity.npz $(REG)/frames.json $(CAL)/calibration.json $(CAL)/image_map.json configs/control.toml | $(STAMP)
	$(CTENDO) run-control --path $(PLN)/path.json --cavity $(SEG)/cavity.npz --ct $(PH)/ct \
	  --frames $(REG)/frames.json --calibration $(CAL)/calibration.json --image-map $(CAL)/image_map.json \
	  --seed $(SEED) --out-dir $(RUN)

$(REP)/report.md: $(RUN)/run.npz $(PLN)/path.json $(CAL)/calibration.json $(XR)/tips.json | $(STAMP)
	$(CTENDO) evaluate $(RUN)/run.npz --path $(PLN)/path.json --calibration $(CAL)/calibration.json --out-dir $(REP)

demo: $(REP)/report.md
	@echo "demo done: report at $(REP)/report.md (all outputs in $(DEMO)/)"

clean:
	rm -rf out

# >>> experiment (owned by the evaluation stage: the paper's protocol, 5 trials)
# The paper's Experiments section end to end on the default phantom: one phantom, plan,
# registration and calibration, then EXP_TRIALS closed-loop trials (run-control with noise
# seeds 1..5), then `ctendo evaluate` over all of them. Every target is a real file with its
# configs as prerequisites, so a second `make experiment` re-runs nothing and a changed
# config re-runs only what depends on it.
#
# CTENDO_STAGES is the set-up part of the pipeline as a template of the output root ($(1))
# and the seed of the set-up simulators ($(2)); the demo's phantom .. image_map rules above
# are the same recipes and could be replaced by $(eval $(call CTENDO_STAGES,$(DEMO),$(SEED))).
# Config prerequisites go through $(wildcard) so a stage whose config file is optional
# still builds.
cfg = $(wildcard $(addprefix configs/,$(addsuffix .toml,$(1))))

define CTENDO_STAGES
$(1)/phantom/phantom.json $(1)/phantom/landmarks.mrk.json $(1)/phantom/truth.npz &: $$(call cfg,phantom) | $$(STAMP)
	$$(CTENDO) phantom --seed $(2) --out-dir $(1)/phantom

$(1)/segment/cavity.npz $(1)/segment/segment.json &: $(1)/phantom/phantom.json $(1)/phantom/landmarks.mrk.json $$(call cfg,segment) | $$(STAMP)
	$$(CTENDO) segment-ct $(1)/phantom/ct --landmarks $(1)/phantom/landmarks.mrk.json --out-dir $(1)/segment

$(1)/plan/path.json: $(1)/segment/cavity.npz $(1)/phantom/landmarks.mrk.json $$(call cfg,plan endoscope) | $$(STAMP)
	$$(CTENDO) plan $(1)/segment/cavity.npz --landmarks $(1)/phantom/landmarks.mrk.json --seed $(2) --out $$@

$(1)/register/markers.json: $(1)/plan/path.json $$(call cfg,setup) | $$(STAMP)
	$$(CTENDO) simulate markers --path $(1)/plan/path.json --seed $(2) --out $$@

$(1)/register/frames.json: $(1)/register/markers.json $(1)/plan/path.json $$(call cfg,register) | $$(STAMP)
	$$(CTENDO) register $(1)/register/markers.json --path $(1)/plan/path.json --out-dir $(1)/register

$(1)/calib/calib-data.npz: $$(call cfg,endoscope rizon4 setup) | $$(STAMP)
	$$(CTENDO) simulate calib-data --seed $(2) --out $$@

$(1)/calib/calibration.json: $(1)/calib/calib-data.npz $$(call cfg,calibrate) | $$(STAMP)
	$$(CTENDO) calibrate $(1)/calib/calib-data.npz --out $$@

$(1)/calib/image-points.json: $(1)/plan/path.json $$(call cfg,setup) | $$(STAMP)
	$$(CTENDO) simulate image-points --path $(1)/plan/path.json --seed $(2) --out $$@

$(1)/calib/image_map.json: $(1)/calib/image-points.json $$(call cfg,calibrate) | $$(STAMP)
	$$(CTENDO) calibrate image-map $(1)/calib/image-points.json --out $$@
endef

EXP := out/experiment
EXP_TRIALS ?= 1 2 3 4 5
EXP_RUNS := $(foreach i,$(EXP_TRIALS),$(EXP)/run-$(i)/run.npz)
EXP_REPORT := $(EXP)/report/report.md

$(eval $(call CTENDO_STAGES,$(EXP),0))

# One trial per noise seed: the seed of run-control's simulated C-arm, detector and plant.
$(EXP)/run-%/run.npz $(EXP)/run-%/run.json &: $(EXP)/plan/path.json $(EXP)/segment/cavity.npz $(EXP)/register/frames.json $(EXP)/calib/calibration.json $(EXP)/calib/image_map.json $(EXP)/phantom/phantom.json $(call cfg,control setup xray detect endoscope rizon4) | $(STAMP)
	$(CTENDO) run-control --path $(EXP)/plan/path.json --cavity $(EXP)/segment/cavity.npz --ct $(EXP)/phantom/ct \
	  --frames $(EXP)/register/frames.json --calibration $(EXP)/calib/calibration.json \
	  --image-map $(EXP)/calib/image_map.json --seed $* --out-dir $(EXP)/run-$*

$(EXP_REPORT): $(EXP_RUNS) $(EXP)/plan/path.json $(EXP)/calib/calibration.json $(EXP)/calib/calib-data.npz $(EXP)/calib/image_map.json $(EXP)/phantom/phantom.json $(call cfg,evaluate setup) | $(STAMP)
	$(CTENDO) evaluate $(EXP_RUNS) --path $(EXP)/plan/path.json --calibration $(EXP)/calib/calibration.json \
	  --calib-data $(EXP)/calib/calib-data.npz --image-map $(EXP)/calib/image_map.json --ct $(EXP)/phantom/ct \
	  --out-dir $(EXP)/report

# The trials are independent: run EXP_JOBS at a time (output kept per target).
EXP_JOBS ?= 2
experiment:
	@$(MAKE) --no-print-directory -j$(EXP_JOBS) --output-sync=target $(EXP_REPORT)
	@echo "experiment done: $(words $(EXP_TRIALS)) trials, report at $(EXP_REPORT) (all outputs in $(EXP)/)"
# <<< experiment
