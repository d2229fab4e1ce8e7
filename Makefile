# Set-up and entry points. `make demo` and `make test` are the two commands a fresh machine needs.

PY ?= python3
VENV := .venv
STAMP := $(VENV)/.installed

.PHONY: venv browser demo test bench story

venv: $(STAMP)

# Re-installs whenever pyproject.toml or constraints.txt changes; a deleted .venv takes the stamp with it.
# constraints.txt holds the versions the committed FE stores were filled with (see CONTRIBUTING.md).
$(STAMP): pyproject.toml constraints.txt
	test -x $(VENV)/bin/python || $(PY) -m venv $(VENV)
	$(VENV)/bin/pip install -c constraints.txt -e '.[test]'
	touch $@

demo: venv
	$(VENV)/bin/targetmotion demo --out runs/demo

# The planning station's browser tests drive Debian's Chromium; installed here when missing (as root, with apt-get).
browser:
	@if command -v chromium >/dev/null && command -v chromedriver >/dev/null; then :; \
	elif [ "$$(id -u)" = 0 ]; then apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium chromium-driver >/dev/null; \
	else echo "chromium and chromedriver are missing: sudo apt-get install chromium chromium-driver (the browser tests skip without them)"; fi

# Default suite, then the slow tests; "no tests collected" (exit 5) is fine for the slow run only.
test: venv browser
	$(VENV)/bin/python -m pytest
	$(VENV)/bin/python -m pytest -m slow; rc=$$?; if [ $$rc -eq 5 ]; then echo "no slow tests collected"; exit 0; fi; exit $$rc

# The repository's own jobs keep their results under runs/ (an installed toolkit uses its state home).
bench story: export TARGETMOTION_HOME = $(CURDIR)/runs

bench: venv
	$(VENV)/bin/python scripts/bench_fem.py
	$(VENV)/bin/python scripts/effect_signatures.py
	$(VENV)/bin/python scripts/bench_elastography.py

# The model-vs-measurement story: a hidden rupture found by diagnose, applied, the error falling (MLflow).
story: venv
	PY=$(VENV)/bin/python TM=$(VENV)/bin/targetmotion bash scripts/rupture_story.sh
