# Quick start: `make demo` (solve and plot the canonical domains) and `make test`.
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
	mkdir -p $(OUT)
	for d in straight left right; do \
	  $(BIN)/srhc-pde solve meshes/$$d.toml -o $(OUT)/$$d.npz && \
	  $(BIN)/srhc-pde plot $(OUT)/$$d.npz -o $(OUT)/$$d.png || exit 1; \
	done
	@echo "demo figures in $(OUT)/"

test: $(STAMP)
	$(BIN)/python -m pytest -q

test-all: $(STAMP)
	$(BIN)/python -m pytest -q -m ''

bench: $(STAMP)
	$(BIN)/python validation/bench_solve.py

meshes: $(STAMP)
	$(BIN)/python meshes/make_meshes.py

clean:
	rm -rf $(VENV) $(OUT) .pytest_cache
