# mdh: two commands on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3.11
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
NP126  := .venv-np126
# pytest-xdist workers for `make test` (one per core; each test file runs whole in one worker, so its
# module-scoped fixtures are built once). `make test TEST_JOBS=0` runs the suite in one process.
TEST_JOBS ?= auto

.PHONY: demo test venv bench clean addon

$(STAMP): pyproject.toml
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "mdh: need $(PYTHON) (Python >= 3.11) on PATH, or run: make PYTHON=python3"; exit 2; }
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	@# the distribution was called mdh before it became mdh-crashlab: drop an old editable install
	$(BIN)/python -m pip uninstall --quiet --yes mdh 2>/dev/null || true
	$(BIN)/python -m pip install --quiet -e '.[test,batch]'
	@# bpy 5.0 declares numpy<2 but runs with numpy 2: its other requirements with their own
	@# dependencies, then bpy alone (README "Blender")
	$(BIN)/python -m pip install --quiet 'zstandard>=0.22' 'requests>=2.31' 'cython>=3'
	$(BIN)/python -m pip install --quiet --no-deps 'bpy==5.0.*'
	@# numpy 1.26 only (the generation Blender bundles): tests run the add-on's vendored layer in it
	test -x $(NP126)/bin/python || $(PYTHON) -m venv $(NP126)
	$(NP126)/bin/python -m pip install --quiet --disable-pip-version-check 'numpy==1.26.*'
	@touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(BIN)/mdh demo --out results

test: $(STAMP)
	$(BIN)/python -m pytest -q -n $(TEST_JOBS) --dist loadfile

addon: $(STAMP)
	$(BIN)/python scripts/build_addon.py --out dist

bench: $(STAMP)
	$(BIN)/python scripts/bench_solve.py

clean:
	rm -rf $(VENV) $(NP126) results .pytest_cache
