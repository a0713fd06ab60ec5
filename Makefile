# The two commands of the README: `make demo` (the main job) and `make test`.
# Both create and reuse .venv through scripts/bootstrap.sh.
VENV := .venv
PY := $(VENV)/bin/python

.PHONY: demo test bootstrap bench clean

bootstrap:
	@bash scripts/bootstrap.sh

demo: bootstrap
	$(PY) -m piezoarm_ros.cli demo --out runs/demo

test: bootstrap
	$(PY) -m pytest -q -p no:cacheprovider test

bench: bootstrap
	$(PY) bench/bench_core.py

clean:
	rm -rf $(VENV) build install log runs
