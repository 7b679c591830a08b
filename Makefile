# Two commands on a fresh machine: `make demo` (a real gait computation with figures) and
# `make test`. Each creates the virtual environment it needs.
PYTHON ?= python3
VENV   ?= .venv
BIN     = $(VENV)/bin
OUT    ?= out

.PHONY: demo test test-slow bench bench-quick clean

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[test]'
	touch $@

demo: $(VENV)/.installed
	mkdir -p $(OUT)
	$(BIN)/slipgen generate
	$(BIN)/slipgen solve nc_hopper --gait HP --fix y=1.5 --out $(OUT)/nc_hopper_HP.json
	$(BIN)/slipgen simulate nc_hopper --orbit $(OUT)/nc_hopper_HP.json --strides 2 \
		--plot $(OUT)/nc_hopper_HP_stride.png --animate $(OUT)/nc_hopper_HP.gif
	$(BIN)/slipgen solve slip --gait run --out $(OUT)/slip_run.json
	$(BIN)/slipgen continue nc_hopper --gait HP --from y=1.1 --to y=8.78 --switch \
		--max-points 60 --quiet --out $(OUT)/nc_hopper_HP_branches.json \
		--plot $(OUT)/nc_hopper_HP_branches.png
	@echo "figures, orbit and branch files in $(OUT)/"

test: $(VENV)/.installed
	$(BIN)/python -m pytest -q

test-slow: $(VENV)/.installed
	$(BIN)/python -m pytest -q -m slow

bench: $(VENV)/.installed
	$(BIN)/python -m benchmarks

bench-quick: $(VENV)/.installed
	$(BIN)/python -m benchmarks --quick

clean:
	rm -rf $(OUT) generated/*.so generated/*.c generated/*.json generated/flow generated/steps
