# mdh: two commands on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3.11
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
NP126  := .venv-np126

.PHONY: demo test venv bench clean addon

$(STAMP): pyproject.toml
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "mdh: need $(PYTHON) (Python >= 3.11) on PATH, or run: make PYTHON=python3"; exit 2; }
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test,batch]'
	$(BIN)/python -m pip install --quiet --no-deps 'bpy==5.0.*' 'zstandard>=0.22' 'requests>=2.31'
	@# numpy 1.26 only (the generation Blender bundles): tests run the add-on's vendored layer in it
	test -x $(NP126)/bin/python || $(PYTHON) -m venv $(NP126)
	$(NP126)/bin/python -m pip install --quiet --disable-pip-version-check 'numpy==1.26.*'
	@touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(BIN)/python scripts/demo.py --out results

test: $(STAMP)
	$(BIN)/python -m pytest -q

addon: $(STAMP)
	$(BIN)/python scripts/build_addon.py --out dist

bench: $(STAMP)
	$(BIN)/python scripts/bench_solve.py

clean:
	rm -rf $(VENV) $(NP126) results .pytest_cache
