# The two commands of the README: `make demo` and `make test`.
# Each first runs an idempotent setup: Debian packages, a virtual environment in .venv and the
# package installed into it. A second run skips every step that is already done.

SHELL := /bin/bash
.SHELLFLAGS := -o pipefail -c
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMPS := .stamps
CPP_BUILD := build/cpp
SANITIZE_BUILD := build/sanitize
# pip warns about every package missing from this machine's local wheel folders; drop the noise.
QUIET_PIP := 2>&1 | { grep -v "^WARNING: Location" || true; }
JOBS ?= $(shell nproc)

APT_PACKAGES := g++ libeigen3-dev libmujoco-dev libfcl-dev libccd-dev doctest-dev zlib1g-dev \
                nlohmann-json3-dev libosmesa6 libgl1 libglib2.0-0
# Sources whose change triggers a rebuild of the installed package.
PACKAGE_SOURCES := pyproject.toml CMakeLists.txt $(shell find cpp bindings python -type f \
                   -not -path '*/__pycache__/*' 2>/dev/null)

export MUJOCO_GL ?= osmesa
export PYOPENGL_PLATFORM ?= osmesa

.PHONY: setup demo lint format test test-cpp test-noreach test-sanitize test-python bench fuzz stubs wheel clean

setup: $(STAMPS)/installed

$(STAMPS)/apt:
	@mkdir -p $(STAMPS)
	@missing=$$(for p in $(APT_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || echo $$p; done); \
	if [ -n "$$missing" ]; then \
	  echo "apt-get install $$missing"; \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -qq && \
	  DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq $$missing >/dev/null; \
	fi
	@touch $@

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip $(QUIET_PIP)

# Build tools, then every runtime dependency with the extras, at the versions of constraints.txt.
$(STAMPS)/deps: $(STAMPS)/apt $(PY) pyproject.toml constraints.txt
	$(PY) -m pip install -q -c constraints.txt "scikit-build-core>=0.10" "pybind11>=2.12" "cmake>=3.18" ninja \
	  torch diffusers robosuite mujoco "pytest>=7" "hypothesis>=6" "nbclient>=0.8" "nbformat>=5.9" "ipykernel>=6" \
	  "jsonschema>=4.0" ruff clang-format $(QUIET_PIP)
	@touch $@

$(STAMPS)/installed: $(STAMPS)/deps $(PACKAGE_SOURCES)
	$(PY) -m pip install -q -c constraints.txt --no-build-isolation ".[all,test]" $(QUIET_PIP)
	@touch $@

demo: setup
	$(VENV)/bin/keypose demo

test-cpp: $(STAMPS)/apt $(STAMPS)/deps
	$(VENV)/bin/cmake -S . -B $(CPP_BUILD) -G Ninja -DCMAKE_BUILD_TYPE=Release \
	  -DKEYPOSE_BUILD_TESTS=ON -DKEYPOSE_BUILD_BENCHMARKS=ON >/dev/null
	$(VENV)/bin/cmake --build $(CPP_BUILD) -j $(JOBS)
	cd $(CPP_BUILD) && ../../$(VENV)/bin/ctest --output-on-failure

# The C++ suites again, built with AddressSanitizer and UndefinedBehaviorSanitizer: any memory
# error, leak or undefined behaviour fails the run.
test-sanitize: $(STAMPS)/apt $(STAMPS)/deps
	$(VENV)/bin/cmake -S . -B $(SANITIZE_BUILD) -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo \
	  -DKEYPOSE_BUILD_TESTS=ON \
	  -DCMAKE_CXX_FLAGS="-fsanitize=address,undefined -fno-omit-frame-pointer -fno-sanitize-recover=all" \
	  >/dev/null
	$(VENV)/bin/cmake --build $(SANITIZE_BUILD) -j $(JOBS) --target keypose_tests replay_weights replay_map replay_label
	cd $(SANITIZE_BUILD) && ASAN_OPTIONS=detect_leaks=1:abort_on_error=1 \
	  UBSAN_OPTIONS=print_stacktrace=1 ../../$(VENV)/bin/ctest --output-on-failure

# libFuzzer on the C++ readers and the labeller (tests/fuzz), FUZZ_SECONDS each (not part of
# `make test`): clang, ASan + UBSan, starting from the seed corpora; new inputs that reach new
# code go to build/fuzz/corpus/<harness>, crashes to build/fuzz/crash-*.
FUZZ_PACKAGES := clang libclang-rt-14-dev libomp-dev
FUZZ_SECONDS ?= 600
FUZZ_BUILD := build/fuzz
fuzz: $(STAMPS)/apt $(STAMPS)/deps
	@missing=$$(for p in $(FUZZ_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || echo $$p; done); \
	if [ -n "$$missing" ]; then \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq $$missing >/dev/null; \
	fi
	$(VENV)/bin/cmake -S . -B $(FUZZ_BUILD) -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo \
	  -DCMAKE_CXX_COMPILER=clang++ -DKEYPOSE_BUILD_FUZZERS=ON \
	  -DCMAKE_CXX_FLAGS="-fsanitize=fuzzer-no-link,address,undefined -fno-sanitize-recover=all" >/dev/null
	$(VENV)/bin/cmake --build $(FUZZ_BUILD) -j $(JOBS) --target fuzz_weights fuzz_map fuzz_label
	for h in weights map label; do \
	  mkdir -p $(FUZZ_BUILD)/corpus/$$h && \
	  (cd $(FUZZ_BUILD) && ./fuzz_$$h -max_total_time=$(FUZZ_SECONDS) -rss_limit_mb=4096 -print_final_stats=1 \
	    corpus/$$h ../../tests/fuzz/corpus/$$h 2>&1 | tail -12) || exit 1; \
	done

# Type stubs of the compiled module for editors and type checkers (python/keypose/_core.pyi);
# rerun after changing a binding (tests/python/test_install.py checks that they name every symbol).
stubs: setup
	$(PY) -m pip install -q "pybind11-stubgen>=2.5" $(QUIET_PIP)
	$(VENV)/bin/pybind11-stubgen keypose._core -o build/stubs
	cp build/stubs/keypose/_core.pyi python/keypose/_core.pyi

# A manylinux wheel in $(WHEEL_DIR): the wheel pip builds from this checkout, repaired by
# auditwheel, which copies the libraries the extension links (MuJoCo, FCL, libccd, octomap,
# qhull, tinyxml2, lodepng, libgomp) into keypose.libs/ and points the extension's RPATH there,
# and tags it with the oldest manylinux that its glibc and libstdc++ symbols allow.
# tests/python/test_install.py builds its wheel with this target.
WHEEL_DIR ?= dist
$(STAMPS)/wheel-tools: $(PY)
	@mkdir -p $(STAMPS)
	$(PY) -m pip install -q -c constraints.txt "auditwheel>=6.1,<7" "patchelf>=0.17,<0.20" $(QUIET_PIP)
	@touch $@

wheel: $(STAMPS)/deps $(STAMPS)/wheel-tools
	@raw=$$(mktemp -d) && trap 'rm -rf "$$raw"' EXIT && \
	$(PY) -m pip wheel -q --no-deps --no-build-isolation -w "$$raw" . $(QUIET_PIP) && \
	PATH="$(abspath $(VENV))/bin:$$PATH" $(VENV)/bin/auditwheel repair -w "$(WHEEL_DIR)" "$$raw"/keypose-*.whl

test-python: setup
	$(PY) -m pytest -q tests/python

# The core without the reachability maps (KEYPOSE_WITH_REACH=OFF builds with no MuJoCo or FCL).
test-noreach: $(STAMPS)/apt $(STAMPS)/deps
	$(VENV)/bin/cmake -S . -B build/noreach -G Ninja -DCMAKE_BUILD_TYPE=Release -DKEYPOSE_BUILD_TESTS=ON \
	  -DKEYPOSE_WITH_REACH=OFF >/dev/null
	$(VENV)/bin/cmake --build build/noreach -j $(JOBS)
	cd build/noreach && ../../$(VENV)/bin/ctest --output-on-failure

test: test-cpp test-noreach test-sanitize test-python

# Style: ruff (lint and format, pyproject.toml) on the Python code and notebooks, clang-format
# (.clang-format) on the C++; nothing is changed, a difference fails. `make format` applies them.
LINT_PY := python tests benchmarks notebooks
LINT_CXX = $(shell git ls-files 'cpp/*.cpp' 'cpp/*.hpp' 'bindings/*.cpp' 'tests/cpp/*.cpp' 'tests/cpp/*.hpp' \
                    'tests/fuzz/*.cpp' 'benchmarks/*.cpp')

lint: $(STAMPS)/deps
	$(VENV)/bin/ruff check $(LINT_PY)
	$(VENV)/bin/ruff format --check $(LINT_PY)
	$(VENV)/bin/clang-format --dry-run --Werror $(LINT_CXX)

format: $(STAMPS)/deps
	$(VENV)/bin/ruff check --fix $(LINT_PY)
	$(VENV)/bin/ruff format $(LINT_PY)
	$(VENV)/bin/clang-format -i $(LINT_CXX)

bench: setup
	$(PY) benchmarks/bench_label.py

clean:
	rm -rf build dist $(STAMPS)
