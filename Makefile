# The two commands of the README: `make demo` and `make test`.
# Each creates the project-local .venv with pip when it is missing, installs the
# package into it, then runs its job. Nothing outside .venv is installed.
PYTHON ?= python3.11
VENV := .venv
STAMP := $(VENV)/.installed

.PHONY: demo test install extension clean

install: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(VENV)/bin/python || $(PYTHON) -m venv $(VENV)
	$(VENV)/bin/python -m pip install --quiet --upgrade pip
	$(VENV)/bin/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/hps demo --out demo_out

# The lint gate first (rules in pyproject.toml), then the suite.
test: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/python -m pytest

# The Blender extension: dist/hps-<version>-<platform>.zip (install it in Blender with
# Edit > Preferences > Get Extensions > Install from Disk).
extension: $(STAMP)
	$(VENV)/bin/python scripts/build_extension.py --out dist

clean:
	rm -rf $(VENV) demo_out dist wheels
