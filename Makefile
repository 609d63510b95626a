# Two commands do all set-up on a fresh machine: `make demo` and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	# The CPU build of torch, pinned so pip never pulls the multi-GB CUDA build.
	$(BIN)/pip install -q torch==2.13.0
	# The formats extra (dv-processing for AEDAT 4, tonic) so that every test runs, none skips; the libraries
	# that make an episode's bytes at the versions of constraints.txt.
	$(BIN)/pip install -q -c constraints.txt -e '.[formats]'
	touch $(STAMP)

.PHONY: install demo test test-slow bench paper paper-quick clean
install: $(STAMP)

demo: $(STAMP)
	MUJOCO_GL=egl $(BIN)/python generate.py

test: $(STAMP)
	MUJOCO_GL=egl $(BIN)/python -m pytest -q

test-slow: $(STAMP)
	MUJOCO_GL=egl $(BIN)/python -m pytest -q -m slow

bench: $(STAMP)
	MUJOCO_GL=egl $(BIN)/python -m evgrasp.bench

paper: $(STAMP)
	MUJOCO_GL=egl $(BIN)/python generate.py reproduce --workers 2 --report docs/validation.md

paper-quick: $(STAMP)
	MUJOCO_GL=egl $(BIN)/python generate.py reproduce --quick --workers 2

clean:
	rm -rf $(VENV) build *.egg-info
