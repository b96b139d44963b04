# The README's two commands: `make demo` (set up, run the main job) and `make test`.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
OUT    ?= out/demo

.PHONY: setup demo test test-slow system clean

setup: $(VENV)/.installed

# System libraries the wheels load (open3d needs libusb-1.0; numba/open3d need libgomp) and
# SuiteSparse + OpenBLAS, which scikit-sparse (extra `fast`) builds against.
system:
	@bash scripts/setup_system.sh

$(VENV)/.installed: pyproject.toml
	@$(MAKE) --no-print-directory system
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[dev,peers,fast,mkl]' || { \
	  echo "scikit-sparse (extra 'fast') or MKL (extra 'mkl') did not install: trying each alone" >&2; \
	  $(BIN)/pip install -q -e '.[dev,peers]'; \
	  $(BIN)/pip install -q -e '.[dev,peers,mkl]' || echo "no MKL: CHOLMOD or SuperLU factors" >&2; \
	  $(BIN)/pip install -q -e '.[dev,peers,fast]' || echo "no scikit-sparse: SuperLU fallback" >&2; }
	@touch $@

demo: setup
	$(BIN)/bsi-icp demo -o $(OUT)

test: setup
	$(BIN)/python -m pytest

test-slow: setup
	$(BIN)/python -m pytest -m slow

clean:
	rm -rf $(VENV) out .pytest_cache
