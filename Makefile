# musculo_ros: `make demo` runs the main job, `make test` all tests, on a fresh machine.
# Both create .venv from requirements.txt if needed and colcon-build the package
# into build/ and install/, then run against that install tree.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.requirements-installed
BUILD_STAMP := install/.musculo_ros-built
SOURCES := $(shell find musculo_ros config launch resource rviz foxglove -type f -not -name '*.pyc') \
           setup.py setup.cfg package.xml
# Run inside the install tree, as `source install/setup.bash` does for a ROS user.
IN_INSTALL := source $(BIN)/activate && source install/setup.bash &&

.PHONY: venv build test demo report bench docs soak portability clean

venv: $(STAMP)

$(STAMP): requirements.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -r requirements.txt
	touch $@

build: $(BUILD_STAMP)

$(BUILD_STAMP): $(STAMP) $(SOURCES)
	source $(BIN)/activate && colcon --log-base log build --base-paths . \
	    --build-base build --install-base install --event-handlers console_cohesion-
	@source $(BIN)/activate && colcon list --base-paths . | grep -q '(ros.ament_python)' \
	    || { echo 'colcon did not see an ament_python package: is catkin-pkg installed?' >&2; exit 1; }
	touch $@

# One process by default. TEST_WORKERS=N runs two phases: first every test not marked
# node_processes (pytest.ini) on N pytest-xdist workers, each in a DDS domain of its own
# (test/conftest.py), each test file whole on one worker (--dist loadfile), so a module's
# fixture (a simulated run, a Dask cluster) still runs once; then the tests that start
# the package's node processes, in one process. (Beside a CPU hog, two workers for
# everything failed 2 of 1320 tests, both several node processes talking DDS.) Both
# phases always run; make test fails if either does. Not the default, because it saves
# little: on 2 cores (AMD EPYC, quiet, clean clone of 0343ea9) the two phases took 578 s
# against 595 s in one process, since the node-process tests alone take 350 to 405 s and
# the rest already spread their work over both cores (numba's threads, Dask's workers).
# `pytest -n 2 -m 'not node_processes' test` is the quick check: about 3 minutes.
# TEST_ARGS go to pytest in each phase (e.g. TEST_ARGS=--durations=20).
TEST_WORKERS ?= 0
TEST_ARGS ?=
test: build
ifeq ($(TEST_WORKERS),0)
	$(IN_INSTALL) pytest -q $(TEST_ARGS) test
else
	@status=0; \
	echo "make test: phase 1 of 2, tests not marked node_processes, $(TEST_WORKERS) workers"; \
	start=$$SECONDS; \
	$(IN_INSTALL) pytest -q -n $(TEST_WORKERS) --dist loadfile -m 'not node_processes' \
	    $(TEST_ARGS) test || status=1; \
	echo "make test: phase 1 took $$((SECONDS - start)) s"; \
	echo "make test: phase 2 of 2, tests marked node_processes, one process"; \
	start=$$SECONDS; \
	$(IN_INSTALL) pytest -q -m node_processes $(TEST_ARGS) test || status=1; \
	echo "make test: phase 2 took $$((SECONDS - start)) s"; \
	exit $$status
endif

demo: build
	$(IN_INSTALL) bash scripts/demo.sh $(if $(VIEW),--view)

report: build
	$(IN_INSTALL) for case in config/paper_*.yaml; do install/musculo_ros/lib/musculo_ros/stability_report --params-file $$case; echo; done

# Each benchmark updates its own section of bench/results.json (machine, commit, date,
# figures), and refuses to from a tree with uncommitted changes unless
# MUSCULO_ROS_BENCH_ALLOW_UNCOMMITTED=1; bench/readme_tables.py prints the speed tables
# from that file, and scripts/gen_docs.py writes them into docs/performance.md.
bench: build
	$(IN_INSTALL) python bench/bench_model.py
	$(IN_INSTALL) ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST python bench/bench_sim_rig.py
	$(IN_INSTALL) ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST python bench/bench_closed_loop_load.py
	$(IN_INSTALL) ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST python bench/bench_encoder_driver.py
	$(IN_INSTALL) ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST python bench/bench_encoder_driver.py --rate 1000 --duration 30
	$(IN_INSTALL) ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST python bench/bench_rig_view.py
	$(IN_INSTALL) ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST python bench/bench_rig_view.py --foxglove
	$(IN_INSTALL) python bench/bench_batch.py
	$(IN_INSTALL) python bench/bench_mujoco.py
	$(IN_INSTALL) python bench/bench_design_sweep.py
	$(IN_INSTALL) python bench/readme_tables.py
	$(IN_INSTALL) python scripts/gen_docs.py

# The generated pages of docs/ (parameters, performance, dependability); no ROS needed.
docs: venv
	$(BIN)/python scripts/gen_docs.py

# Not part of `make test`: the demo and the DDS tests many times, alone and beside
# a CPU hog, into log/soak-<date>/ (settings: see the header of scripts/soak.sh).
soak: build
	$(IN_INSTALL) bash scripts/soak.sh

# Not part of `make test`: the numerical tests with numba compiling for another
# CPU, with numba off, and with NumPy's maths rounding otherwise (scripts/portability.sh).
portability: build
	$(IN_INSTALL) bash scripts/portability.sh

clean:
	rm -rf build install log
