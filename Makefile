# The two quick-start commands. Each sets up what it needs first (scripts/setup.sh, idempotent).
.PHONY: demo test setup

setup:
	@bash scripts/setup.sh

demo: setup
	MUJOCO_GL=$${MUJOCO_GL:-egl} .venv/bin/egopose demo

test: setup
	MUJOCO_GL=$${MUJOCO_GL:-egl} .venv/bin/python -m pytest
