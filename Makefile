# pixviz: `make demo` and `make test` do their own set-up on a fresh clone.
PYTHON ?= python3
VENV ?= .venv
# The CPU build of torch. On this project's machines pip takes it from a local wheel in seconds; an unpinned
# torch would pull a multi-GB CUDA build. A torch already in the venv (or, with SYSTEM_SITE_PACKAGES=1, in the
# system Python) is kept: set TORCH_SPEC= to never install one.
TORCH_SPEC ?= torch==2.13.0
SYSTEM_SITE_PACKAGES ?= 0
BIN := $(VENV)/bin
STAMP := $(VENV)/.pixviz-installed

.PHONY: install test lint demo bench clean

install: $(STAMP)

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(if $(filter 1,$(SYSTEM_SITE_PACKAGES)),--system-site-packages) $(VENV)
	@if $(BIN)/python -c "import torch" 2>/dev/null; then \
		echo "install: keeping torch $$($(BIN)/python -c 'import torch; print(torch.__version__)')"; \
	elif [ -n "$(TORCH_SPEC)" ]; then \
		$(BIN)/python -m pip install --quiet "$(TORCH_SPEC)"; \
	fi
	$(BIN)/python -m pip install --quiet -e ".[test]"
	@touch $(STAMP)

test: $(STAMP)
	$(BIN)/ruff check .
	PIXVIZ_PROGRESS=0 $(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check .

demo: $(STAMP)
	$(BIN)/pixviz demo

bench: $(STAMP)
	$(BIN)/pixviz bench

clean:
	rm -rf $(VENV) build *.egg-info
