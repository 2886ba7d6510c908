# Two commands do all set-up: `make demo` (the main job, `calibkit demo`: every stage
# end to end, one page in reports/demo/)
# and `make test`. Both create .venv with uv from the pinned Python 3.12, with bytecode compiled.
PY312 := $(or $(shell p=$$(pyenv prefix 3.12.1 2>/dev/null) && echo $$p/bin/python),$(shell command -v python3.12))
VENV := .venv
STAMP := $(VENV)/.installed
export UV_PYTHON_DOWNLOADS := never

.PHONY: setup demo calibrate-bundled test test-quick bench clean

setup: $(STAMP)

$(STAMP): pyproject.toml uv.lock
	@test -n "$(PY312)" || { echo "Python 3.12 not found (pyenv 3.12.1 or python3.12 on PATH)"; exit 1; }
	$(PY312) -m pip install -q --disable-pip-version-check uv
	$(PY312) -m uv sync --frozen --python $(PY312) --extra test --compile-bytecode
	$(VENV)/bin/python -m compileall -q calibkit  # imports never compile source, whatever PYTHONDONTWRITEBYTECODE says
	@touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/calibkit demo --out reports/demo

calibrate-bundled: $(STAMP)
	$(VENV)/bin/calibkit calibrate sessions/synth-fisheye -o reports/synth-fisheye/model.json
	$(VENV)/bin/calibkit report sessions/synth-fisheye --out reports/synth-fisheye

# every test, on two pytest-xdist workers (the machine's two cores: 9 min 46 s against 12 min 21 s serial)
test: $(STAMP)
	$(VENV)/bin/python -m pytest -q -n 2

# every test but those marked slow (pyproject.toml's markers), on two pytest-xdist workers:
# a check while working
test-quick: $(STAMP)
	$(VENV)/bin/python -m pytest -q -m "not slow" -n 2

bench: $(STAMP)
	for b in bench_core bench_cli bench_detect bench_from_images ocamcalib_agreement bench_undistort bench_crosscheck ground_truth bench_laser bench_ceiling bench_slam; do $(VENV)/bin/python benchmarks/$$b.py || exit 1; done

clean:
	rm -rf $(VENV) .pytest_cache
