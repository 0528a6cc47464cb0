# The two commands of the README:
#   make demo   set everything up, then run the main job on the embedded default clip
#   make test   set everything up, then run the whole test suite (what .ci/run calls)
VENV ?= .venv
PY := $(VENV)/bin/python

.PHONY: setup demo test bench addon clean

setup:
	@bash scripts/setup.sh

demo: setup
	$(VENV)/bin/facecore demo --out out/demo

test: setup
	$(PY) -m pytest -q -ra --timeout=900

bench: setup
	$(PY) bench/run.py --out bench/results/latest.json

addon: setup
	$(PY) build_addon.py --out dist

clean:
	rm -rf $(VENV) build dist out *.egg-info
