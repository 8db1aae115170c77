# Both targets bootstrap .venv on first use; nothing needs installing by hand.
PY ?= python3
VENV := .venv
VPY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
OUT ?= out/demo

.PHONY: demo test bench results clean venv

venv: $(STAMP)

# uv (from PyPI, into the venv) installs the project and its ~90 dependencies in ~25 s where pip took
# 100-400 s (parallel downloads, no bytecode compile); tests/test_wheel.py reuses its cache. pip stays
# the fallback when uv cannot be had.
$(STAMP): pyproject.toml protocols/codec/_mavsign.c
	@test -x $(VPY) || $(PY) -m venv $(VENV)
	$(VPY) -m pip install --quiet 'uv>=0.5' && $(VPY) -m uv pip install --quiet --python $(VPY) -e '.[test]' \
		|| { $(VPY) -m pip install --quiet --upgrade pip && $(VPY) -m pip install --quiet -e '.[test]'; }
	@touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/gcs demo --out $(OUT)

# WORKERS: pytest-xdist workers (the fleets group stays on one of them; tests/conftest.py)
WORKERS ?= 2
test: $(STAMP)
	$(VPY) -m pytest -q -n $(WORKERS) --dist loadgroup

bench: $(STAMP)
	$(VPY) bench/fuzzy_engine.py

# Rerun every benchmark and rewrite the generated part of docs/results.md (RESULTS_ARGS=--quick: smoke run).
results: $(STAMP)
	$(VPY) bench/results.py $(RESULTS_ARGS)

clean:
	rm -rf $(VENV) out .pytest_cache build protocols/codec/_mavsign.*.so
