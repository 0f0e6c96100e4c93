# ndf2hf — quick start:  make run  (install + demo sweep + report)   make test  (the test suite)
VENV ?= .venv
PY := $(VENV)/bin/python
export MLFLOW_DISABLE_TELEMETRY := true

.PHONY: venv run test test-fast ui server bench clean-runs

venv: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	python3 -m venv $(VENV)
	$(VENV)/bin/pip install -q --upgrade pip
	$(VENV)/bin/pip install -q -e '.[dev,render]'
	touch $@

# The main job end to end on the embedded default (local sqlite store ./mlflow.db, no server):
# the seed paper's four experiments and our tuned preset, then a report in ./report/.
run: venv
	$(PY) -m pipelines.synthesize -m experiment=paper_basic,paper_theta,paper_phi,paper_final,tuned
	$(PY) -m pipelines.report report.out=report

# Two pytest workers (pytest-xdist), a test file each at a time (module fixtures are built once):
# most tests wait on a subprocess, a store or a server, so the 2-core machine runs two at once.
# Then the cluster tests (Slurm, PostgreSQL, a server restarted mid-sweep) one at a time: their
# timings are the machine's, and one of them failed once beside the other worker's load.
test: venv
	$(PY) -m pytest -q -n 2 --dist loadfile --durations=20 -m "not cluster"
	$(PY) -m pytest -q --durations=5 -m cluster

test-fast: venv
	$(PY) -m pytest -q -n 2 --dist loadfile -m "not slow"

ui: venv
	$(VENV)/bin/mlflow ui --backend-store-uri sqlite:///$(CURDIR)/mlflow.db --host 127.0.0.1 --port 5000 --workers 1

# A shared tracking server on http://127.0.0.1:5000 (sqlite file and artifacts in ./tracking-server/);
# runs log to it with mlflow.tracking_uri=http://127.0.0.1:5000. Options: scripts/tracking_server.sh --help
server: venv
	PYTHON=$(abspath $(PY)) scripts/tracking_server.sh

bench: venv
	$(PY) benchmarks/bench_anneal.py
	$(PY) benchmarks/bench_solvers.py

clean-runs:
	rm -rf mlflow.db mlruns mlartifacts outputs multirun report
