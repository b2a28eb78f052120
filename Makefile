# PRIMAS for Blender. `make demo` and `make test` work on a fresh clone: both create .venv on first use.
PYTHON ?= python3.11
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: demo demo-quick test test-fast test-blender45 lint bench fig3 extension clean-venv

# Blender 4.5 LTS: a second venv with bpy 4.5.4 runs the add-on tests (those marked blender)
VENV45  := .venv45
PY45    := $(VENV45)/bin/python
STAMP45 := $(VENV45)/.installed

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -e '.[dev]'
	@touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/primas demo --out out/demo

demo-quick: $(STAMP)
	$(VENV)/bin/primas demo --quick --out out/demo-quick

test: $(STAMP) lint
	$(PY) -m pytest -q
	$(MAKE) --no-print-directory test-blender45

$(STAMP45): pyproject.toml
	@test -x $(PY45) || $(PYTHON) -m venv $(VENV45)
	$(PY45) -m pip install --quiet --disable-pip-version-check -e '.[test]' bpy==4.5.4
	@touch $(STAMP45)

test-blender45: $(STAMP45)
	$(PY45) -m pytest -q -m "blender and not slow" -p no:cacheprovider

test-fast: $(STAMP)
	$(PY) -m pytest -q -m "not slow"

lint: $(STAMP)
	$(VENV)/bin/ruff check .

bench: $(STAMP)
	$(PY) benchmarks/run_all.py

extension: $(STAMP)
	$(PY) .ci/build_extension.py --out dist

fig3: $(STAMP)
	$(VENV)/bin/primas fig3 --out out/fig3

clean-venv:
	rm -rf $(VENV)
