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

.PHONY: help install demo test bench badinput eval-detect eval-landmarks sweep sweep-detectors sweep-cohort experiment train-tip-heatmap clean

help:
	@echo "make demo        install, run the pipeline on the default phantom into out/demo/"
	@echo "make test        install, run the test suite"
	@echo "make bench       install, run benchmarks/ (figures and ratios)"
	@echo "make eval-detect tip detection per family of frames, most from renderers the training"
	@echo "                 never calls (DETECT_FAMILIES=all, DETECT_N=300) into out/eval/detect.json;"
	@echo "                 on your own labelled frames: DETECT_FRAMES=F DETECT_TRUTH=tips.json"
	@echo "make eval-landmarks  proposed nostril/ostium/target against the phantoms' truth, seeds"
	@echo "                 LANDMARK_SEEDS=0-19, into out/eval/landmarks.json"
	@echo "make sweep       the closed-loop study (seeds 0-19 x calibrated, faults) on Dask into"
	@echo "                 out/sweep/closed-loop/ (resumable; SWEEP_ARGS=\"--workers 1\")"
	@echo "make sweep-detectors  the same once per tip detector (classic, heatmap)"
	@echo "make sweep-cohort  segment-ct + landmarks + plan over a folder of CTs (phantoms as a"
	@echo "                 stand-in cohort, one with a blocked ostium) into out/cohort/sweep/"
	@echo "make badinput    every command against the bad-input corpus (about 400 cases, one"
	@echo "                 process each; BADINPUT_ARGS=\"--only plan/\") into out/badinput/"
	@echo "make experiment  the paper's protocol (5 trials) into out/experiment/"
	@echo "make train-tip-heatmap  the default detector's weights by the shipped recipe, on"
	@echo "                 today's generator, into out/train/tip_heatmap.pt (three steps on"
	@echo "                 two cores, 89 min; each step a file, so an interrupted run resumes)"
	@echo "make clean       remove out/ (keeps .venv)"

# ---------------------------------------------------------------- installation (stamped)
# System packages: open3d needs libusb-1.0 at import time; dicom3tools ships dciodvfy, the
# DICOM validator the tests run on the phantom's series. Each is checked on its own.
$(VENV)/.stamp-system:
	@PKGS=""; \
	ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0' || PKGS="$$PKGS libusb-1.0-0"; \
	command -v dciodvfy >/dev/null 2>&1 || PKGS="$$PKGS dicom3tools"; \
	if [ -n "$$PKGS" ]; then \
	  echo "installing system packages:$$PKGS"; \
	  SUDO=""; [ "$$(id -u)" = 0 ] || SUDO=sudo; \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq $$PKGS >/dev/null; \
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

# The bad-input corpus (ctendo_cli/evaluation/badinput_cases.py; issue #23): exit 1 or 2, one
# line naming the file or flag, nothing written, under 10 s and 1 GiB per case.
badinput: $(STAMP)
	$(BIN)/python benchmarks/badinput.py --work out/badinput $(BADINPUT_ARGS)

bench: $(STAMP)
	@for b in benchmarks/bench_*.py; do echo "== $$b"; $(BIN)/python $$b; done

# Tip detection per family of frames (ctendo_cli/evaluation/detect_eval.py; issue #20); on your
# own labelled frames instead: make eval-detect DETECT_FRAMES=frames.tif DETECT_TRUTH=tips.json
# (DETECT_PIXEL_MM=0.3 where the file records no pixel size).
DETECT_FAMILIES ?= all
DETECT_N ?= 300
DETECT_FRAMES ?=
DETECT_TRUTH ?=
DETECT_PIXEL_MM ?=
eval-detect: $(STAMP)
	@mkdir -p out/eval
	$(BIN)/python benchmarks/eval_detect.py $(if $(DETECT_FRAMES),--frames $(DETECT_FRAMES) \
	  $(if $(DETECT_TRUTH),--truth $(DETECT_TRUTH)) $(if $(DETECT_PIXEL_MM),--pixel-mm $(DETECT_PIXEL_MM)),\
	  --families $(DETECT_FAMILIES)) --n $(DETECT_N) --methods heatmap,learned,classic --json out/eval/detect.json

# The closed-loop study (seeds 0-19 x calibrated, faults) as a sweep on a Dask LocalCluster
# (ctendo_cli/sweep/; issue #22). Resumes where it stopped; SWEEP_ARGS e.g. --workers 1.
SWEEP_ARGS ?=
sweep: $(STAMP)
	$(CTENDO) sweep configs/sweeps/closed-loop.toml --out-dir out/sweep/closed-loop $(SWEEP_ARGS)

# The same study once per tip detector (classic: no training; heatmap: the default).
sweep-detectors: $(STAMP)
	$(CTENDO) sweep configs/sweeps/closed-loop-detectors.toml --out-dir out/sweep/closed-loop-detectors $(SWEEP_ARGS)

# A cohort sweep (segment-ct + landmarks + plan per CT) over phantom series standing in for
# patients' scans: seeds 0-3 (seed 3 without landmarks: proposed) and seed 4 with its ostium
# blocked (its plan fails and is reported; the others finish).
COHORT := out/cohort
$(COHORT)/cts/.stamp: | $(STAMP)
	@for s in 0 1 2 3; do $(CTENDO) --quiet phantom --seed $$s --out-dir $(COHORT)/cts/phantom-$$s >/dev/null; done
	rm -f $(COHORT)/cts/phantom-3/landmarks.mrk.json
	$(CTENDO) --quiet phantom --seed 4 --block-ostium --out-dir $(COHORT)/cts/blocked-4 >/dev/null
	@touch $@
sweep-cohort: $(COHORT)/cts/.stamp
	$(CTENDO) sweep configs/sweeps/cohort-phantoms.toml --out-dir $(COHORT)/sweep $(SWEEP_ARGS)

# The heat-map detector's weights by the shipped recipe (configs/detect.toml, README): the coarse
# net, the fine net on the coarse net's peaks in fresh frames, then the calibration. Each step is
# a file, so an interrupted run resumes at its step; the drawn samples are cached. Not installed
# over the shipped weights: use them with detect.toml's heatmap_weights. 89 min on two cores
# (50, 34 and 5 min), measured with the generator's version 2 (version 3 is not timed idle).
TRAIN ?= out/train
TRAIN_ARGS ?= --generator-frames 24000 --n-frames 3000 --seed 11 --jobs 2 --threads 2 --cache-dir $(TRAIN)/cache
COARSE_ARGS ?= --epochs 8
FINE_ARGS ?= --epochs 10 --mine-frames 8000 --candidates 8
CALIBRATE_ARGS ?= --generator-frames 2000 --seed 21 --candidates 4
$(TRAIN)/coarse.pt: | $(STAMP)
	$(CTENDO) train-tip-heatmap $(TRAIN_ARGS) $(COARSE_ARGS) --out $@
$(TRAIN)/uncalibrated.pt: $(TRAIN)/coarse.pt
	$(CTENDO) train-tip-heatmap $(TRAIN_ARGS) --coarse-from $< $(FINE_ARGS) --out $@
$(TRAIN)/tip_heatmap.pt: $(TRAIN)/uncalibrated.pt
	cp $< $(TRAIN)/calibrating.pt
	$(CTENDO) calibrate-tip-heatmap --weights $(TRAIN)/calibrating.pt $(CALIBRATE_ARGS)
	mv $(TRAIN)/calibrating.pt $@
train-tip-heatmap: $(TRAIN)/tip_heatmap.pt
	@echo "weights at $(TRAIN)/tip_heatmap.pt (detect.toml: heatmap_weights = \"$(TRAIN)/tip_heatmap.pt\")"

# Landmark proposal on phantom seeds against their truth (ctendo_cli/evaluation/landmarks_eval.py; issue #24).
LANDMARK_SEEDS ?= 0-19
eval-landmarks: $(STAMP)
	@mkdir -p out/eval
	$(BIN)/python benchmarks/eval_landmarks.py --seeds $(LANDMARK_SEEDS) --blocked-seeds 0-2 \
	  --json out/eval/landmarks.json

# ---------------------------------------------------------------- the pipeline, as templates
# Each stage's target is a real output file with its inputs and configs as prerequisites, so a
# second run re-runs nothing and a changed config re-runs only what depends on it. The stages
# are templates of the output root, so the demo and the experiment share one set of recipes.
# Config prerequisites go through $(wildcard) so a stage whose config file is optional builds.
cfg = $(wildcard $(addprefix configs/,$(addsuffix .toml,$(1))))

# Set-up part of the pipeline: $(1) output root, $(2) seed of the set-up simulators.
define CTENDO_STAGES
$(1)/phantom/phantom.json $(1)/phantom/landmarks.mrk.json $(1)/phantom/truth.npz &: $$(call cfg,phantom) | $$(STAMP)
	$$(CTENDO) phantom --seed $(2) --out-dir $(1)/phantom

$(1)/segment/cavity.npz $(1)/segment/segment.json &: $(1)/phantom/phantom.json $(1)/phantom/landmarks.mrk.json $$(call cfg,segment) | $$(STAMP)
	$$(CTENDO) segment-ct $(1)/phantom/ct --landmarks $(1)/phantom/landmarks.mrk.json --out-dir $(1)/segment

$(1)/plan/path.json: $(1)/segment/cavity.npz $(1)/phantom/landmarks.mrk.json $$(call cfg,plan endoscope) | $$(STAMP)
	$$(CTENDO) plan $(1)/segment/cavity.npz --landmarks $(1)/phantom/landmarks.mrk.json --seed $(2) --out $$@

$(1)/landmarks/landmarks.mrk.json $(1)/landmarks/landmarks.json &: $(1)/segment/cavity.npz $(1)/phantom/landmarks.mrk.json $$(call cfg,landmarks endoscope) | $$(STAMP)
	$$(CTENDO) landmarks $(1)/segment/cavity.npz --reference $(1)/phantom/landmarks.mrk.json --out $(1)/landmarks/landmarks.mrk.json

$(1)/landmarks/path.json: $(1)/segment/cavity.npz $(1)/landmarks/landmarks.mrk.json $$(call cfg,plan endoscope) | $$(STAMP)
	$$(CTENDO) plan $(1)/segment/cavity.npz --landmarks $(1)/landmarks/landmarks.mrk.json --seed $(2) --out $$@

$(1)/register/markers.json: $(1)/plan/path.json $$(call cfg,setup register) | $$(STAMP)
	$$(CTENDO) simulate markers --path $(1)/plan/path.json --seed $(2) --out $$@

$(1)/register/frames.json: $(1)/register/markers.json $(1)/plan/path.json $$(call cfg,register) | $$(STAMP)
	$$(CTENDO) register $(1)/register/markers.json --path $(1)/plan/path.json --out-dir $(1)/register

$(1)/calib/calib-data.npz: $$(call cfg,endoscope rizon4 setup) | $$(STAMP)
	$$(CTENDO) simulate calib-data --seed $(2) --out $$@

$(1)/calib/calibration.json: $(1)/calib/calib-data.npz $$(call cfg,calibrate) | $$(STAMP)
	$$(CTENDO) calibrate $(1)/calib/calib-data.npz --out $$@

$(1)/calib/image-points.json: $(1)/plan/path.json $$(call cfg,setup xray) | $$(STAMP)
	$$(CTENDO) simulate image-points --path $(1)/plan/path.json --seed $(2) --out $$@

$(1)/calib/image_map.json: $(1)/calib/image-points.json $$(call cfg,calibrate) | $$(STAMP)
	$$(CTENDO) calibrate image-map $(1)/calib/image-points.json --out $$@
endef

# One closed-loop trial: $(1) output root, $(2) trial folder, $(3) noise seed of the simulated
# C-arm, detector and plant.
define CTENDO_TRIAL
$(2)/run.npz $(2)/run.json &: $(1)/plan/path.json $(1)/segment/cavity.npz $(1)/register/frames.json $(1)/calib/calibration.json $(1)/calib/image_map.json $(1)/phantom/phantom.json $$(call cfg,control setup xray detect endoscope rizon4) | $$(STAMP)
	$$(CTENDO) run-control --path $(1)/plan/path.json --cavity $(1)/segment/cavity.npz --ct $(1)/phantom/ct \
	  --frames $(1)/register/frames.json --calibration $(1)/calib/calibration.json \
	  --image-map $(1)/calib/image_map.json --seed $(3) --out-dir $(2)
endef

# The report over trials: $(1) output root, $(2) the trials' run.npz files.
define CTENDO_REPORT
$(1)/report/report.md: $(2) $(1)/plan/path.json $(1)/calib/calibration.json $(1)/calib/calib-data.npz $(1)/calib/image_map.json $(1)/phantom/phantom.json $$(call cfg,evaluate setup) | $$(STAMP)
	$$(CTENDO) evaluate $(2) --path $(1)/plan/path.json --calibration $(1)/calib/calibration.json \
	  --calib-data $(1)/calib/calib-data.npz --image-map $(1)/calib/image_map.json --ct $(1)/phantom/ct \
	  --out-dir $(1)/report
endef

# ---------------------------------------------------------------- make demo: one trial
DEMO := out/demo
$(eval $(call CTENDO_STAGES,$(DEMO),$(SEED)))
$(eval $(call CTENDO_TRIAL,$(DEMO),$(DEMO)/run,$(SEED)))
$(eval $(call CTENDO_REPORT,$(DEMO),$(DEMO)/run/run.npz))

# The demo also shows tip detection on a few simulated C-arm frames.
$(DEMO)/xray/frames.npz: $(DEMO)/phantom/phantom.json $(DEMO)/plan/path.json $(call cfg,setup xray) | $(STAMP)
	$(CTENDO) simulate xray --ct $(DEMO)/phantom/ct --path $(DEMO)/plan/path.json --n-frames 8 --seed $(SEED) --out-dir $(DEMO)/xray

$(DEMO)/xray/tips.json: $(DEMO)/xray/frames.npz $(call cfg,detect) | $(STAMP)
	$(CTENDO) detect-tip $(DEMO)/xray/frames.npz --out $@ --overlays $(DEMO)/xray/overlays

demo: $(DEMO)/report/report.md $(DEMO)/xray/tips.json $(DEMO)/landmarks/path.json
	@echo "demo done: report at $(DEMO)/report/report.md (all outputs in $(DEMO)/)"

# ---------------------------------------------------------------- make experiment: the paper's protocol
# One phantom, plan, registration and calibration, then EXP_TRIALS closed-loop trials with
# noise seeds 1..5, then `ctendo evaluate` over all of them.
EXP := out/experiment
EXP_TRIALS ?= 1 2 3 4 5
EXP_RUNS := $(foreach i,$(EXP_TRIALS),$(EXP)/run-$(i)/run.npz)
$(eval $(call CTENDO_STAGES,$(EXP),0))
$(foreach i,$(EXP_TRIALS),$(eval $(call CTENDO_TRIAL,$(EXP),$(EXP)/run-$(i),$(i))))
$(eval $(call CTENDO_REPORT,$(EXP),$(EXP_RUNS)))

# The trials are independent: run EXP_JOBS at a time (output kept per target).
EXP_JOBS ?= 2
experiment:
	@$(MAKE) --no-print-directory -j$(EXP_JOBS) --output-sync=target $(EXP)/report/report.md
	@echo "experiment done: $(words $(EXP_TRIALS)) trials, report at $(EXP)/report/report.md (all outputs in $(EXP)/)"

clean:
	rm -rf out
