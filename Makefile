# Two entry points (see README): `make demo` runs the main job, `make test` runs the test suite.
# Both create or reuse the virtual environment .venv, install the pinned dependencies and the
# workspace packages, and run. DDS never leaves loopback and every run gets its own domain id.
PYTHON ?= python3
VENV ?= .venv
PKGS := rcm_core rcm_interfaces_py rcm_world rcm_sim_node rcm_navigator_node rcm_critic_node rcm_bringup rcm_trainer
BIN := $(VENV)/bin
DATA ?= data
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export ROS_DOMAIN_ID ?= $(shell echo $$(( $$$$ % 90 + 10 )))
export AMENT_PREFIX_PATH := $(abspath $(VENV))
export PIP_DISABLE_PIP_VERSION_CHECK := 1

.PHONY: all install demo test world world-v4 baselines bench results results-long lint clean colcon

all: install

$(VENV)/.deps: requirements.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q -r requirements.txt
	touch $@

# The shipped checkpoints (*.pt) are among the sources, so a re-export reinstalls them.
# A regular (not editable) install: editable wheels drop data_files, which carry the ament index
# marker; tools/ros2_run_shims.py then gives the executables the lib/<pkg>/ layout `ros2 run` needs.
# The one custom interface (the critic's scoring service), generated and compiled into the venv.
MSGS := $(wildcard src/rcm_msgs/srv/*.srv) src/rcm_msgs/CMakeLists.txt src/rcm_msgs/package.xml tools/build_msgs.py
$(VENV)/.msgs: $(VENV)/.deps $(MSGS)
	$(BIN)/python tools/build_msgs.py --source src/rcm_msgs --build build/rcm_msgs
	touch $@

SOURCES := $(shell find src tools -name '*.py' -o -name '*.pt' -o -name '*.cfg' -o -name '*.xml' -o -name '*.yaml' -o -path '*/resource/*' | grep -v '/build/')
$(VENV)/.installed: $(VENV)/.msgs $(SOURCES)
	$(BIN)/pip install -q --no-deps --no-build-isolation --force-reinstall $(addprefix ./src/,$(PKGS))
	$(BIN)/python tools/ros2_run_shims.py $(PKGS)
	test -x $(BIN)/rcm_world
	touch $@

install: $(VENV)/.installed

$(DATA)/default/stats.json: $(VENV)/.installed
	$(BIN)/rcm_world --preset default --out $(DATA)/default

world: $(DATA)/default/stats.json

# world v4 (the default before v5 added 38 val_unseen houses; every house of it is v5's): pipeline v12's world
$(DATA)/v4/stats.json: $(VENV)/.installed
	$(BIN)/rcm_world --preset default --extra-unseen-houses 0 --out $(DATA)/v4

world-v4: $(DATA)/v4/stats.json

baselines: world
	$(BIN)/rcm_baselines --data $(DATA)/default --out results/baselines

# The main job: the three nodes and the recorder over DDS on val_unseen of the default world.
demo: world
	$(BIN)/rcm_demo --data $(DATA)/default --split val_unseen --episodes 20 --out demo_out

# Two workers (pytest-xdist): the DDS tests mostly wait on discovery and their nodes, so two at once
# take 0.6 of the serial time on 2 cores; `pytest tests` alone still runs them one by one.
test: install
	$(BIN)/ruff check src tests bench tools
	$(BIN)/python -m pytest -q -n 2 tests

bench: world
	$(BIN)/python bench/bench_env.py --data $(DATA)/default --out bench/out/env.json
	$(BIN)/python bench/bench_train.py --data $(DATA)/default --out bench/out/train.json
	$(BIN)/python bench/bench_stack.py --data $(DATA)/default --out bench/out/stack.json
	$(BIN)/python bench/bench_startup.py --data $(DATA)/default --out bench/out/startup.json
	$(BIN)/python bench/bench_dropout.py --data $(DATA)/default --out bench/out/dropout.json
	$(BIN)/python bench/bench_lanes.py --data $(DATA)/default --out bench/out/lanes.json
	$(BIN)/python bench/bench_eval.py --data $(DATA)/default --out bench/out/eval.json

# The paper's tables on the default world (3 seeds; under an hour each on 2 cores, in two lanes):
# pipeline v17 on world v5; resumes per seed and stage, and takes a seed kept in results/v17/seedN/
results: world
	$(BIN)/rcm_train pipeline --data $(DATA)/default --out runs/v17 --seeds 0 1 2 --results results/v17 --set rl.iterations=600 --set rl.patience=100 --set supervised.speaker_follower_iterations=2000

# pipeline v12's schedule on its world, v4 (140-160 min a seed on 2 cores with AMX bf16); resumes per
# seed and stage, and takes a seed kept in results/v12/seedN/ without training it again
results-long: world-v4
	$(BIN)/rcm_train pipeline --schedule long --data $(DATA)/v4 --out runs/v12 --seeds 0 1 2 --results results/v12

lint: install
	$(BIN)/ruff check src tests bench tools

colcon: install
	CMAKE_PREFIX_PATH=$(abspath $(VENV)) $(BIN)/colcon build --base-paths src --build-base build/colcon --install-base install \
	  --cmake-args -DPython3_EXECUTABLE=$(abspath $(BIN))/python -DBUILD_TESTING=OFF

clean:
	rm -rf $(VENV) build install log src/*/build src/*/*.egg-info
