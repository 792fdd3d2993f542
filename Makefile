# Set-up is idempotent: the venv is re-installed only when pyproject.toml or the native kernel's
# sources change (a C++ toolchain comes from apt when missing), and libLLVM 19
# (needed by Mitsuba's fast llvm_ad_rgb variant) is installed only when it is missing, as are
# the shader tests' tools (Mesa's CPU Vulkan device, glslangValidator, spirv-val).
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
LLVM_SO := /usr/lib/x86_64-linux-gnu/libLLVM.so.19.1
export DRJIT_LIBLLVM_PATH ?= $(LLVM_SO)

.PHONY: setup llvm shader-tools demo test lint study bench clean

setup: $(STAMP) llvm shader-tools

# The native kernel is compiled by the install (scikit-build-core, CMakeLists.txt): rebuild when
# a C++ source or the CMake file changes. CMake itself comes from PyPI when missing.
NATIVE_SRC := CMakeLists.txt $(wildcard hdao_diff/_native/*.cc hdao_diff/_native/*.h)

$(STAMP): pyproject.toml $(NATIVE_SRC)
	@if ! command -v c++ >/dev/null 2>&1; then \
	  if command -v apt-get >/dev/null 2>&1; then \
	    echo "installing a C++ toolchain (g++) for the native kernel"; \
	    apt-get update -q && apt-get install -y -q g++; \
	  else echo "error: no C++ compiler (c++) and no apt-get; install g++ or clang++" >&2; exit 1; fi; \
	fi
	@if ! $(PY) -c "import os, sysconfig; exit(not os.path.exists(os.path.join(sysconfig.get_paths()['include'], 'Python.h')))"; then \
	  if command -v apt-get >/dev/null 2>&1; then \
	    echo "installing the Python headers (python3-dev) for the native kernel"; \
	    apt-get update -q && apt-get install -y -q python3-dev; \
	  else echo "error: Python.h missing and no apt-get; install your Python's headers" >&2; exit 1; fi; \
	fi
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

# The emitted shaders run on lavapipe (mesa-vulkan-drivers) and compile with glslang-tools and
# spirv-tools; without them (and no apt-get) the shader tests are skipped or fail, as said.
LVP_ICD := $(wildcard /usr/share/vulkan/icd.d/lvp_icd.*.json)
shader-tools:
	@if [ -z "$(LVP_ICD)" ] || ! command -v glslangValidator >/dev/null 2>&1 || \
	    ! command -v spirv-val >/dev/null 2>&1; then \
	  if command -v apt-get >/dev/null 2>&1; then \
	    echo "installing lavapipe, glslang and SPIRV-Tools for the shader tests"; \
	    apt-get update -q && apt-get install -y -q mesa-vulkan-drivers glslang-tools spirv-tools; \
	  else echo "warning: no apt-get; install Mesa's Vulkan drivers (lavapipe), glslang and" \
	    "SPIRV-Tools for the shader tests"; fi; \
	fi

demo: setup
	$(BIN)/hdao-fit

test: setup
	$(BIN)/python -m pytest -n 2 --dist loadgroup -q

# The edit loop: all but the tests marked slow (renders, fits, notebooks, long compiles).
.PHONY: test-fast
test-fast: setup
	$(BIN)/python -m pytest -n 2 --dist loadgroup -q -m "not slow"

# C++ style: clang-format pinned to major 14 (Debian 12's clang-format-14; other majors format
# differently), installed from apt when missing; the style is .clang-format.
CLANG_FORMAT ?= clang-format-14
CXX_SRC := $(wildcard hdao_diff/_native/*.cc hdao_diff/_native/*.h)

.PHONY: clang-format format
clang-format:
	@if ! command -v $(CLANG_FORMAT) >/dev/null 2>&1; then \
	  if command -v apt-get >/dev/null 2>&1; then \
	    echo "installing clang-format 14 for the C++ style check"; \
	    apt-get update -q && apt-get install -y -q clang-format-14; \
	  else echo "error: $(CLANG_FORMAT) missing and no apt-get; install clang-format 14" >&2; exit 1; fi; \
	fi
	@$(CLANG_FORMAT) --version | grep -q "version 14\." || \
	  { echo "error: $(CLANG_FORMAT) is not clang-format 14: $$($(CLANG_FORMAT) --version)" >&2; exit 1; }

lint: setup clang-format
	$(BIN)/ruff check .
	$(CLANG_FORMAT) --dry-run --Werror $(CXX_SRC)
	# repeated code (6+ lines, settings in pyproject.toml): pylint exits non-zero on a block
	$(BIN)/python -m pylint --disable=all --enable=duplicate-code --score=n hdao_diff fit tests

# Rewrites the C++ sources in the committed style.
format: clang-format
	$(CLANG_FORMAT) -i $(CXX_SRC)

# The native kernel under ASan + UBSan: its own build (build/sanitize), loaded by a NumPy-only
# pytest (HDAO_NATIVE_LIB, libasan preloaded) running the property test (FUZZ_EXAMPLES
# examples), the edge cases, the pixel subsets and the bit-identity hashes. A few minutes.
SAN_DIR := build/sanitize
FUZZ_EXAMPLES ?= 1500
.PHONY: sanitize
sanitize: setup
	PATH="$(abspath $(BIN)):$$PATH" cmake -S . -B $(SAN_DIR) -G Ninja -DHDAO_SANITIZE=ON -DCMAKE_BUILD_TYPE=Release \
	  -DPython_EXECUTABLE=$(abspath $(BIN)/python) >/dev/null
	PATH="$(abspath $(BIN)):$$PATH" cmake --build $(SAN_DIR)
	LD_PRELOAD="$$(c++ -print-file-name=libasan.so) $$(c++ -print-file-name=libubsan.so)" \
	  ASAN_OPTIONS=detect_leaks=0:abort_on_error=1 UBSAN_OPTIONS=halt_on_error=1:print_stacktrace=1 \
	  HDAO_NATIVE_LIB="$$(ls $(abspath $(SAN_DIR))/_lib*.so)" HDAO_FUZZ_EXAMPLES=$(FUZZ_EXAMPLES) \
	  $(BIN)/python -m pytest -p no:xdist -p no:cacheprovider -q -k "not torch and not jax" \
	  tests/test_native_fuzz.py tests/test_native_reliability.py tests/test_native_identity.py \
	  tests/test_native_pixels.py

study: setup
	$(BIN)/python -m benchmarks.study $(ARGS)

bench: setup
	$(BIN)/python -m benchmarks.bench

clean:
	rm -rf $(VENV) out .pytest_cache build
