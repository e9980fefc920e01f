# Set-up and the main jobs. `make demo` and `make test` are all a new user needs.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp

.PHONY: venv demo test test-fast bench screenshots clean

venv: $(STAMP)

$(STAMP): pyproject.toml
	@$(PYTHON) -c 'import sys; assert sys.version_info >= (3, 11), "estim needs Python >= 3.11, found " + sys.version' 
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[test]"
	@touch $(STAMP)

demo: $(STAMP)
	$(BIN)/estim demo   # the catch of lund2002: out/catch.rrd, out/catch.json

# The whole suite, slow tests and notebooks included (nbmake executes notebooks/*.ipynb), on JOBS
# worker processes (pytest-xdist; JOBS=0: in make's own pytest process, the tests in file order).
JOBS ?= 2

test: $(STAMP)
	XDG_CONFIG_HOME=$(CURDIR)/.venv/xdg MPLBACKEND=Agg $(BIN)/python -m pytest -n $(JOBS) --nbmake tests notebooks

test-fast: $(STAMP)
	XDG_CONFIG_HOME=$(CURDIR)/.venv/xdg MPLBACKEND=Agg $(BIN)/python -m pytest -n $(JOBS) -m "not slow" tests

bench: $(STAMP)
	$(BIN)/estim bench sim

# The pictures of docs/ and the README (about 2 minutes; needs `apt-get install -y mesa-vulkan-drivers`).
screenshots: $(STAMP)
	XDG_CONFIG_HOME=$(CURDIR)/.venv/xdg $(BIN)/python tools/screenshots.py

clean:
	rm -rf $(VENV) build *.egg-info out .pytest_cache .hypothesis
