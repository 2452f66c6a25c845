# One-command entry points over a local virtual environment (.venv).
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install demo test lint bench clean

$(STAMP): pyproject.toml setup.py
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/dlnet reconstruct examples/drive/video.mp4 --intrinsics examples/drive/K.txt \
		--gps examples/drive/gps.csv -o out/

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/lint-imports
	$(BIN)/python -m pytest -q --ignore=tests/inference/test_openvino.py --ignore=tests/inference/test_backend_cli.py
	# OpenVINO's runtime in the same process breaks a later SIGINT test (segfault): its tests run in their own process
	$(BIN)/python -m pytest -q tests/inference/test_openvino.py tests/inference/test_backend_cli.py

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/lint-imports

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_networks.py

clean:
	rm -rf out .pytest_cache
