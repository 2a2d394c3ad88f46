# One-command set-up: every target installs what it needs first, and skips what is already done.
SHELL := /bin/bash
VENV := .venv
PY := $(VENV)/bin/python
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)

# Debian's ROS 1 and the system libraries open3d's wheel links against.
APT_PACKAGES := ros-core python3-rospy python3-rosbag python3-rostest python3-roslaunch \
	python3-rosnode python3-rostopic python3-sensor-msgs python3-std-msgs \
	python3-geometry-msgs python3-visualization-msgs python3-diagnostic-msgs python3-tf2-ros python3-tf2-msgs python3-genpy \
	python3-catkin-pkg catkin librostest-dev rosbash libusb-1.0-0 libgomp1 python3-venv

.PHONY: setup test demo bench clean

setup: $(VENV)/.installed

.stamp-apt: Makefile
	@missing=$$(for p in $(APT_PACKAGES); do dpkg-query -W -f='$${Status}\n' $$p 2>/dev/null | grep -q 'install ok installed' || echo $$p; done); \
	if [ -n "$$missing" ]; then \
		echo "installing Debian packages:" $$missing; \
		$(SUDO) apt-get update -q && DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -q $$missing; \
	fi
	@touch $@

$(VENV)/.installed: .stamp-apt pyproject.toml setup.py
	@[ -x $(PY) ] || /usr/bin/python3 -m venv --system-site-packages $(VENV)
	$(PY) -m pip install -q --disable-pip-version-check -e '.[test]'
	@touch $@

# pytest exits 5 when it collected nothing: that must fail, never pass silently.
test: setup
	$(PY) -m pytest test -q -p no:cacheprovider; rc=$$?; \
	if [ $$rc = 5 ]; then echo "pytest collected no tests" >&2; exit 1; fi; exit $$rc

demo: setup
	$(PY) -m stair_detector demo

bench: setup
	$(PY) bench/run_all.py

clean:
	rm -rf $(VENV) .stamp-apt out build
