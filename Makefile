# The README's two commands: `make demo` (set up, run the main job) and `make test`.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
OUT    ?= out/demo

.PHONY: setup demo test test-slow system clean

# the sources of the compiled (numba) kernels: a change recompiles them in the set-up
KERNELS := $(shell grep -rlE --include='*.py' '^[[:space:]]*@(numba\.)?njit' bsi_icp 2>/dev/null)

setup: $(VENV)/.installed $(VENV)/.kernels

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

# numba compiles each kernel on its first call and caches it in __pycache__ beside the source;
# compiling them here keeps the first registration or deformation from doing it
$(VENV)/.kernels: $(VENV)/.installed $(KERNELS)
	@echo "compiling the solver kernels once (numba, about 4 min on 2 cores; cached for every later run)"
	$(BIN)/python -m bsi_icp.warmup
	@touch $@

demo: setup
	$(BIN)/bsi-icp demo -o $(OUT)

test: setup
	$(BIN)/python -m pytest

test-slow: setup
	$(BIN)/python -m pytest -m slow

clean:
	rm -rf $(VENV) out .pytest_cache
