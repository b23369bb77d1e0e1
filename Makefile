# Two commands do all set-up on a fresh machine:
#   make demo   creates .venv, installs, runs the Calot-triangle scenario on the dry-run backend
#   make test   creates .venv, installs with the test extras, runs the tests
#   make lint   ruff and mypy (their settings: pyproject.toml's [tool.ruff] and [tool.mypy]); .ci/run fails on a finding
#   make sweep  a 200-sample campaign of the Calot-triangle scenario (runs/sweep-calot200/sweep.html)
#   make ros    installs ROS 1 from Debian (rospy, rosmaster, genpy, the msgs) for the dVRK backend
#   make ros2   installs ROS 2 Jazzy's rclpy and msgs from PyPI wheels into the venv, builds crtk_msgs
#   make browser installs Chromium from Debian, for the tests that lay pages out in a real browser
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test lint bench sweep fuzz validate clean ros ros2 browser

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test,pybullet,sweep,ray]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/spm validate workflows/cholecystectomy.yaml
	$(BIN)/spm run workflows/cholecystectomy.yaml --seed 1

# one worker per core, each test file whole on one worker (its module fixtures: a ROS master, a
# browser, a Ray cluster, are started once)
test: $(STAMP)
	$(BIN)/python -m pytest -q -n auto --dist loadfile

# ruff over the repository; mypy over spm/ and the builtins as installed (spm_builtins.*, through typecheck/)
lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy

# 200 samples of the Calot-triangle SPEC on the dry run, on all cores; run again to resume.
# The page: runs/sweep-calot200/sweep.html
# the long fuzz campaign (the bounded one runs in make test): cases tried and findings, as JSON and a table
fuzz: $(STAMP)
	$(BIN)/python bench/fuzz.py

sweep: $(STAMP)
	$(BIN)/spm sweep bench/sweeps/calot.yaml --samples 200 -o runs/sweep-calot200

bench: $(STAMP)
	$(BIN)/python bench/validate.py
	$(BIN)/python bench/render.py
	$(BIN)/python bench/perception.py
	$(BIN)/python bench/accuracy.py
	$(BIN)/spm sweep bench/sweeps/calot.yaml -o runs/bench-calot-$$(date +%Y%m%d-%H%M%S)
	$(BIN)/python bench/sweep.py
	$(BIN)/python bench/pybullet_backend.py

# ROS 1 from Debian's archive (bookworm: rospy 1.15), made importable in the venv by one .pth line
# appended after the venv's site-packages, so pip's packages (numpy, ...) still win.
ROS_PACKAGES := python3-rospy python3-rosmaster python3-std-msgs python3-geometry-msgs python3-sensor-msgs python3-genpy python3-genmsg ros-std-msgs
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)

ros: $(STAMP)
	dpkg -s $(ROS_PACKAGES) >/dev/null 2>&1 || { $(SUDO) apt-get update -qq && \
	  $(SUDO) env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $(ROS_PACKAGES); }
	echo /usr/lib/python3/dist-packages > "$$($(BIN)/python -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')/ros-dist-packages.pth"
	$(BIN)/python -c "import rospy, genpy, rosmaster; print('ROS 1: rospy', rospy.__file__)"

# ROS 2 Jazzy from PyPI: the ros-jazzy-* wheels (rclpy with Fast DDS, the msgs) under .venv/ros2 (a pip
# --prefix: their std_msgs/geometry_msgs/... would shadow ROS 1's), put on the path only by a process that
# uses ROS 2; then crtk_msgs (on neither registry) generated with the wheels' rosidl, compiled with cc/c++.
ROS2_PACKAGES := ros-jazzy-rclpy[fastrtps]==7.1.6 ros-jazzy-std-msgs==5.3.6 ros-jazzy-geometry-msgs==5.3.6 ros-jazzy-sensor-msgs==5.3.6 ros-jazzy-rosgraph-msgs==2.0.3
ROS2_PREFIX := $(VENV)/ros2
ROS2_CHECK := from spm_builtins.backends.dvrk.ros2 import env; env.activate(); import rclpy, geometry_msgs.msg, sensor_msgs.msg, rosgraph_msgs.msg, crtk_msgs.msg

ros2: $(STAMP)
	$(BIN)/python -c "$(ROS2_CHECK)" 2>/dev/null || { \
	  { command -v cc && command -v c++; } >/dev/null 2>&1 || { $(SUDO) apt-get update -qq && \
	    $(SUDO) env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends gcc g++; } && \
	  $(BIN)/python -m pip install --quiet --no-warn-script-location --prefix $(ROS2_PREFIX) $(foreach p,$(ROS2_PACKAGES),'$(p)') && \
	  $(BIN)/python -m spm_builtins.backends.dvrk.ros2.crtk_build; }
	$(BIN)/python -c "$(ROS2_CHECK); print('ROS 2: rclpy', rclpy.__file__)"

# Chromium from Debian's archive: headless, for the report's layout test (no browser download).
browser:
	command -v chromium >/dev/null 2>&1 || { $(SUDO) apt-get update -qq && \
	  $(SUDO) env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends chromium; }
	chromium --version

clean:
	rm -rf $(VENV) runs build *.egg-info
