# Set-up is idempotent: the venv is rebuilt only when pyproject.toml changes, and libLLVM 19
# (needed by Mitsuba's fast llvm_ad_rgb variant) is installed only when it is missing.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
LLVM_SO := /usr/lib/x86_64-linux-gnu/libLLVM.so.19.1
export DRJIT_LIBLLVM_PATH ?= $(LLVM_SO)

.PHONY: setup llvm demo test lint study bench clean

setup: $(STAMP) llvm

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	# torch first, pinned: the CPU build on this disk, not a multi-GB CUDA build.
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e ".[all]"
	touch $(STAMP)

llvm:
	@if [ ! -e $(LLVM_SO) ]; then \
	  if command -v apt-get >/dev/null 2>&1; then \
	    echo "installing libllvm19 for Mitsuba's llvm_ad_rgb variant"; \
	    apt-get update -q && apt-get install -y -q libllvm19; \
	  else echo "warning: $(LLVM_SO) missing and no apt-get; Mitsuba falls back to scalar_rgb"; fi; \
	fi

demo: setup
	$(BIN)/hdao-fit

test: setup
	$(BIN)/python -m pytest -n 2 --dist loadgroup -q

lint: setup
	$(BIN)/ruff check .

study: setup
	$(BIN)/python -m benchmarks.study $(ARGS)

bench: setup
	$(BIN)/python -m benchmarks.bench

clean:
	rm -rf $(VENV) out .pytest_cache
