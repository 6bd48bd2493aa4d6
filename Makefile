# Two commands do all set-up on a fresh machine: `make demo` and `make test`.
# Both create or update .venv idempotently (re-installing only when
# pyproject.toml changes) and then run.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test test-fast lint venv test-deps bench clean lerobot-venv lerobot-rigs

venv: $(STAMP)

# setup.py and the C files: an edited compiled core (agents/sim/_physics_core.c,
# agents/dynamixel/_wire_core.c) is rebuilt in place.
$(STAMP): pyproject.toml setup.py agents/sim/_physics_core.c agents/dynamixel/_wire_core.c
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	touch $(STAMP)

demo: venv
	$(VENV)/bin/igbt demo

# chromium (browser tests), iproute2 and iptables (network-namespace tests), via apt-get
# only when missing.
test-deps:
	bash scripts/install_test_deps.sh

# LeRobot 0.4.4 in its own venv, only for tests/test_recording_lerobot.py (LeRobot loads what we
# write) and tests/test_lerobot_driver.py (its Dynamixel driver and KochFollower on our emulated
# buses); its pins never touch .venv. About 2 minutes from scratch, then nothing (stamp file;
# an edited install script reruns on the built venv).
LEROBOT_STAMP := .venv-lerobot/.installed

lerobot-venv: $(LEROBOT_STAMP)

$(LEROBOT_STAMP): scripts/install_lerobot_venv.sh
	@echo "building .venv-lerobot (lerobot 0.4.4 + CPU-run torch from this disk) for the LeRobot tests"
	bash scripts/install_lerobot_venv.sh .venv-lerobot
	touch $(LEROBOT_STAMP)

test: venv test-deps $(LEROBOT_STAMP)
	$(PY) -m pytest

# LeRobot 0.4.4's own CLIs through the igbt plugin on the koch and bimanual ALOHA rigs, one rig at a
# time (tests/test_lerobot_rigs.py, docs/lerobot.md; about 5 minutes). `make test` runs its koch smoke only.
lerobot-rigs: venv test-deps $(LEROBOT_STAMP)
	IGBT_LEROBOT_RIGS=all $(PY) -m pytest -p no:rerunfailures -q tests/test_lerobot_rigs.py

# Static checks (.ci/run runs them before the tests): ruff lint and format, mypy on the whole tree.
lint: venv
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/mypy

# The unit tests only (neither `system` nor `slow`, tests/conftest.py): under a minute, no browser,
# no network namespaces, no LeRobot venv.
test-fast: venv
	$(PY) -m pytest -q -m "not system and not slow"

bench: venv
	$(PY) benchmarks/run_all.py

clean:
	rm -rf $(VENV) .venv-lerobot build *.egg-info
