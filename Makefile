# Two commands do everything on a fresh machine with only Python: `make demo` and `make test`.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: install demo test lint bench figures clean

install: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: install
	$(BIN)/cobt demo --out demo_out

test: install
	$(BIN)/python -m pytest

lint: install
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy

bench: install
	$(BIN)/cobt bench

# The README's images: a recorded pick-and-place (seed 0), learned, drawn by the CLI.
FIGURES_TMP := build/figures
figures: install
	rm -rf $(FIGURES_TMP) && mkdir -p $(FIGURES_TMP) docs
	$(BIN)/cobt record pick_place -o $(FIGURES_TMP)/pick_place.csv --seed 0
	$(BIN)/cobt learn $(FIGURES_TMP)/pick_place.csv --name cube_to_tray --kb $(FIGURES_TMP)/kb \
	    --plot docs/segmentation.png
	$(BIN)/cobt show cube_to_tray --kb $(FIGURES_TMP)/kb --tree docs/tree.png

clean:
	rm -rf $(VENV) demo_out build *.egg-info
