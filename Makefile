# Quick start: `make demo` (the wall-course mission end to end) and `make test`.
# Both create .venv when missing and install the package with its test extra.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
OUT    ?= demo_out

.PHONY: demo test test-all bench meshes clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/srhc-pde mission wall_course -o $(OUT) --workers 2
	@echo "demo results in $(OUT)/ (summary.md, figure5.png, fan.png)"

test: $(STAMP)
	$(BIN)/python -m pytest -q

test-all: $(STAMP)
	$(BIN)/python -m pytest -q -m ''

bench: $(STAMP)
	$(BIN)/python -m validation.bench_solve
	$(BIN)/python -m validation.bench_solve --levels 1:64 --schemes aligned --goal-patch 0.25 --repeat 3 --against . \
		--json validation/results/bench_goal_patch.json
	$(BIN)/python -m validation.bench_controller
	$(BIN)/python -m validation.bench_montecarlo
	$(BIN)/python -m validation.bench_runtime
	$(BIN)/python -m validation.bench_bundle
	$(BIN)/python -m validation.bench_plan

meshes: $(STAMP)
	$(BIN)/python meshes/make_meshes.py

clean:
	rm -rf $(VENV) $(OUT) .pytest_cache
