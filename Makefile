# Two commands do all set-up on a fresh machine (Python 3.11 and make):
#   make demo   - runs the main job on a copy of the bundled demo project
#   make test   - lint (ruff), types (mypy), then the whole test suite (what .ci/run calls)
# The first use creates .venv and installs the project with every extra: the GUI,
# the plots and the test tools (the core library itself needs none of them).

PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: setup demo lint test gui screenshots demo-project

# An editable install leaves our modules uncompiled (a wheel install compiles them), and
# with PYTHONDONTWRITEBYTECODE set nothing ever writes their .pyc: every command would
# compile ~80 modules at start-up (0.17 s of a 1.7 s demo transfer). A changed file is
# still compiled afresh (Python checks each .pyc against its source).
$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check --upgrade pip
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -e '.[gui,plots,distributed,test]'
	$(BIN)/python -m compileall -q aamcore curator_gui
	touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	$(BIN)/python scripts/run_demo.py

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy aamcore

test: lint
	$(BIN)/python -m pytest

# The GUI works on its own copy of the demo (made once, then kept: your edits stay there
# and the bundled project stays as shipped).
gui: $(STAMP)
	test -d out/demo-gui || $(BIN)/python -c "import shutil; shutil.copytree('projects/demo', 'out/demo-gui')"
	$(BIN)/curator-gui out/demo-gui

screenshots: $(STAMP)
	QT_QPA_PLATFORM=offscreen $(BIN)/python scripts/gui_screenshots.py
	QT_QPA_PLATFORM=offscreen $(BIN)/python scripts/step_screenshots.py

demo-project: $(STAMP)
	$(BIN)/python scripts/make_demo_project.py
