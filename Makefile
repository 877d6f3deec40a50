# Two commands on a fresh machine: `make run` and `make test`.
# Every install takes the pinned versions of constraints.txt (regenerate with `make lock`).
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: run test test-loaded test-all bench mutate lock clean

$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet -c constraints.txt pip
	$(BIN)/python -m pip install --quiet -c constraints.txt -e '.[test]'
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/twin job --out runs/latest

# The viewer's tests drive a real headless browser: Debian's chromium, from the package manager.
CHROMIUM := /usr/bin/chromium

$(CHROMIUM):
	command -v apt-get >/dev/null || { echo "chromium is missing and there is no apt-get"; exit 1; }
	apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null

test: $(STAMP) $(CHROMIUM)
	$(BIN)/python -m pytest -q

# The fast suite on a busy machine: two processes spinning a core each beside it (stopped
# however the suite ends); real-time tests say what they could not judge under that load.
test-loaded: $(STAMP) $(CHROMIUM)
	$(BIN)/python benchmarks/busy.py 2 -- $(BIN)/python -m pytest -q

test-all: $(STAMP) $(CHROMIUM)
	$(BIN)/python -m pytest -q -m ''

bench: $(STAMP)
	OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 NUMBA_NUM_THREADS=1 $(BIN)/twin bench

# The named mutants of tests/mutants.toml against the tests they name (docs/testing.md); not
# part of `make test`.
mutate: $(STAMP)
	$(BIN)/python tests/mutate.py

# Resolve the newest versions pyproject.toml allows in a scratch venv and pin them.
lock:
	rm -rf .venv-lock
	$(PYTHON) -m venv .venv-lock
	.venv-lock/bin/python -m pip install --quiet --upgrade pip
	.venv-lock/bin/python -m pip install --quiet -e '.[test]'
	{ echo "# Pinned versions of every package 'make' installs (CI tested exactly these)."; \
	  echo "# Regenerate deliberately with 'make lock' after changing dependencies in pyproject.toml."; \
	  echo "pip==$$(.venv-lock/bin/python -m pip --version | cut -d' ' -f2)"; \
	  .venv-lock/bin/python -m pip freeze --exclude-editable; } > constraints.txt
	rm -rf .venv-lock

clean:
	rm -rf $(VENV) runs .pytest_cache
