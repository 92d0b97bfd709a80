# Set-up and the two everyday commands (see README.md):
#   make render   renders the README's picture (the MRI and the CT-like scan through presets)
#                 to out/first_run.png, and the three-colour transfer function to out/tf_three_colour.png
#   make test     runs the whole test suite
# Both install what they need on a fresh machine first (Debian's libllvm19 for
# Dr.Jit's CPU backend, then a virtual environment with the pinned packages).

VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
PYTHON3 ?= python3
SUDO    := $(shell [ "$$(id -u)" = 0 ] || echo sudo)

.PHONY: setup render test fuzz bench bench-quick clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	@# Dr.Jit needs an LLVM >= 16 (LLVM 15 aborts kernels that use dr.maximum).
	@# Chromium and its driver: the viewer's end-to-end tests (Playwright drives Debian's browser).
	@( ls /usr/lib/*-linux-gnu/libLLVM.so.19* && command -v chromium && command -v chromedriver ) >/dev/null 2>&1 || \
	  ( $(SUDO) apt-get update && $(SUDO) apt-get install -y libllvm19 chromium chromium-driver )
	$(PYTHON3) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test]'
	touch $@

render: $(STAMP)
	@mkdir -p out
	$(BIN)/python docs/first_run.py -o out/first_run.png
	$(BIN)/mitvol render scenes/tf_three_colour.xml -o out/tf_three_colour.png

test: $(STAMP)
	$(BIN)/python -m pytest -q

# The property-based differential test (tests/test_fuzz.py) at a long budget: 2000
# examples, 5-10 minutes on this project's two shared cores (`make fuzz FUZZ_EXAMPLES=N`
# for another). `make test` runs the same file at its small default budget
# (MITVOL_FUZZ_EXAMPLES=200). Prints how many examples it tried and Hypothesis's statistics.
FUZZ_EXAMPLES ?= 2000
fuzz: $(STAMP)
	MITVOL_FUZZ_EXAMPLES=$(FUZZ_EXAMPLES) $(BIN)/python -m pytest -q -s -p no:cacheprovider \
	  --hypothesis-show-statistics tests/test_fuzz.py

# The benchmarks (benchmarks/README.md), one folder per suite: `bench` runs the accuracy
# suite (speed against error, scaling), the peer suite (VTK, which it installs with OSMesa
# first, and LLVM 19's tools for the loop's machine models; sparse volumes) and the
# viewer's frame time, rewriting docs/benchmarks/ and
# docs/performance.md; `bench-quick` (CI smoke) runs the accuracy suite into out/bench-quick.
bench: $(STAMP)
	@( ls /usr/lib/*-linux-gnu/libOSMesa.so* && command -v llvm-mca-19 ) >/dev/null 2>&1 || \
	  ( $(SUDO) apt-get update && $(SUDO) apt-get install -y libosmesa6 llvm-19 )
	$(BIN)/pip install --quiet -e '.[test,bench]'
	$(BIN)/python benchmarks/accuracy/run.py
	$(BIN)/python -m benchmarks.accuracy.tolerance
	$(BIN)/python benchmarks/peer/peer_compare.py
	$(BIN)/python benchmarks/peer/modes_compare.py
	$(BIN)/python benchmarks/peer/first_image.py
	$(BIN)/python benchmarks/peer/roofline.py
	$(BIN)/python benchmarks/peer/avx2_codegen.py
	$(BIN)/python benchmarks/peer/loop_model.py
	$(BIN)/python benchmarks/peer/sparse_widths.py
	$(BIN)/python benchmarks/viewer/viewer_frame_time.py
	$(BIN)/python benchmarks/data/dicom_load.py
	$(BIN)/python benchmarks/dask/scaling.py
	$(BIN)/python benchmarks/dask/beyond_memory.py
	$(BIN)/python benchmarks/dask/chunk_stats.py
	$(BIN)/python benchmarks/dask/brick_skipping.py
	$(BIN)/python benchmarks/inverse/density_fit.py
	$(BIN)/python benchmarks/inverse/backward_memory.py
	$(BIN)/python benchmarks/inverse/registration.py
	$(BIN)/python benchmarks/common/report.py

bench-quick: $(STAMP)
	$(BIN)/python benchmarks/accuracy/run.py --quick

clean:
	rm -rf $(VENV) out
