# pixviz: `make demo` and `make test` do their own set-up on a fresh clone.
PYTHON ?= python3
VENV ?= .venv
# The CPU build of torch. On this project's machines pip takes it from a local wheel in seconds; an unpinned
# torch would pull a multi-GB CUDA build. A torch already in the venv (or, with SYSTEM_SITE_PACKAGES=1, in the
# system Python) is kept: set TORCH_SPEC= to never install one.
TORCH_SPEC ?= torch==2.13.0
SYSTEM_SITE_PACKAGES ?= 0
# Every install is pinned to the versions the suite runs with (torch aside: TORCH_SPEC); `make upgrade` moves them.
# They need Python 3.11+: CONSTRAINTS= installs the newest releases instead (Python 3.10).
CONSTRAINTS ?= constraints.txt
PIN := $(if $(CONSTRAINTS),-c $(CONSTRAINTS))
BIN := $(VENV)/bin
STAMP := $(VENV)/.pixviz-installed

.PHONY: install upgrade test test-fast lint demo bench default-map clean

install: $(STAMP)

$(STAMP): pyproject.toml $(CONSTRAINTS)
	@test -x $(BIN)/python || $(PYTHON) -m venv $(if $(filter 1,$(SYSTEM_SITE_PACKAGES)),--system-site-packages) $(VENV)
	@if $(BIN)/python -c "import torch" 2>/dev/null; then \
		echo "install: keeping torch $$($(BIN)/python -c 'import torch; print(torch.__version__)')"; \
	elif [ -n "$(TORCH_SPEC)" ]; then \
		$(BIN)/python -m pip install --quiet $(PIN) "$(TORCH_SPEC)"; \
	fi
	$(BIN)/python -m pip install --quiet $(PIN) -e ".[test]"
	@touch $(STAMP)

# Re-resolve every dependency to its newest release (torch held where it is), run the tests, and only when they
# pass write the new pins (atomically). When they fail, constraints.txt stays and the next install goes back to it.
upgrade: $(STAMP)
	@test -n "$(CONSTRAINTS)" || { echo "upgrade: needs CONSTRAINTS (the file to rewrite)"; exit 2; }
	@$(BIN)/python -c 'import torch; print("torch==" + torch.__version__)' > $(VENV)/.torch-pin 2>/dev/null \
		|| : > $(VENV)/.torch-pin
	$(BIN)/python -m pip install --quiet --upgrade --upgrade-strategy eager -c $(VENV)/.torch-pin -e ".[test]"
	@if $(MAKE) --no-print-directory test VENV=$(VENV); then \
		$(BIN)/python -m pip freeze --exclude-editable > $(VENV)/.freeze \
		&& { grep '^#' $(CONSTRAINTS); grep -v -i '^torch==' $(VENV)/.freeze; } > $(CONSTRAINTS).tmp \
		&& mv $(CONSTRAINTS).tmp $(CONSTRAINTS) && touch $(STAMP) \
		&& echo "upgrade: the tests pass with the new versions: commit constraints.txt" \
		&& { git diff --stat -- $(CONSTRAINTS) 2>/dev/null || true; }; \
	else \
		rm -f $(STAMP); \
		echo "upgrade: the tests failed with the new versions; constraints.txt is unchanged (make install restores it)"; \
		exit 1; \
	fi

# Two pytest workers (pytest-xdist), a test file to each: the suite waits on browsers, servers and subprocesses
# as much as it computes (one process used 1.15 of the 2 cores here: 15 min; two workers: see the README).
TEST_WORKERS ?= 2
TEST_ARGS := $(if $(filter-out 0 1,$(TEST_WORKERS)),-n $(TEST_WORKERS) --dist loadfile)

test: $(STAMP)
	$(BIN)/ruff check .
	PIXVIZ_PROGRESS=0 $(BIN)/python -m pytest -q $(TEST_ARGS)

# The edit loop: the suite without the tests marked slow (the longest end-to-end checks).
test-fast: $(STAMP)
	$(BIN)/ruff check .
	PIXVIZ_PROGRESS=0 $(BIN)/python -m pytest -q $(TEST_ARGS) -m "not slow"

lint: $(STAMP)
	$(BIN)/ruff check .

demo: $(STAMP)
	$(BIN)/pixviz demo

bench: $(STAMP)
	$(BIN)/pixviz bench

# Re-make examples/default_map.npz, the default scene's points and tracks that `make demo` uses instead of matching
# and triangulating: the scene generated from scratch (`pixviz synth`, about 6 min), its map exported. Commit it.
default-map: $(STAMP)
	@rm -rf $(VENV)/.default-scene
	$(BIN)/pixviz synth $(VENV)/.default-scene
	$(BIN)/python -m pixviz.data.compact_map $(VENV)/.default-scene examples/default_map.npz
	@rm -rf $(VENV)/.default-scene

clean:
	rm -rf $(VENV) build *.egg-info
