# The README's two commands: `make demo` (set up + main job) and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin

.PHONY: setup demo test lint clean

# Bytecode on both cores (compileall -j 0) instead of pip's one at a time: 28 + 23 s
# instead of 80 s here. Not skipped: with PYTHONDONTWRITEBYTECODE set (as it is here)
# every process would compile numba, pandas and scipy from source again.
$(BIN)/qd: pyproject.toml setup.py qdcli-gymnasium.pth
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet --no-compile -e '.[dev,video,ray,mo]'
	$(BIN)/python -m compileall -q -j 0 \
		"$$($(BIN)/python -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')" > /dev/null
	touch $@

setup: $(BIN)/qd

# The main job: the thesis's experiment grid at a tiny scale (experiments/quick.toml), ending
# in the figures and a summary under results/demo/quick/. Complete runs are skipped, so a
# second `make demo` only redraws; `rm -rf results/demo` to start over.
demo: setup
	$(BIN)/qd maps show validation --out results/demo/validation-map.png
	$(BIN)/qd experiment run experiments/quick.toml --results results/demo --resume

# The suite on every core (pytest-xdist): the engine tests are separate processes, so
# two run side by side; worksteal evens out the long ones at the end. First one tiny real
# run compiles the training step (numba's disk cache) and the modules' bytecode once,
# where every test process of a fresh clone would compile them at the same time.
test: setup
	$(BIN)/ruff check qdcli tests
	$(BIN)/lint-imports
	d=$$(mktemp -d) && $(BIN)/qd train --config quick --seeds 1 --steps 50 --eval-every 0 \
		--workers 1 --results $$d --name warm-up > /dev/null && rm -rf $$d
	$(BIN)/pytest -n auto --dist worksteal

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
