# Two entry points: `make demo` (main job on the simulated rig) and `make test`.
# Both create .venv with Python 3.12 if it is missing and install the project into it
# with the dev extra, which includes the optional plot (matplotlib), rig (pyzmq), mcap and
# docs (mkdocs) extras.
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

# python3.12 from PATH; under pyenv the shim needs a version selected, so fall back to it.
PYTHON312 := $(shell command -v python3.12 >/dev/null 2>&1 && python3.12 -c 'print(1)' >/dev/null 2>&1 && echo python3.12 || \
	( command -v pyenv >/dev/null 2>&1 && v=$$(pyenv versions --bare | grep -E '^3\.12' | tail -1) && [ -n "$$v" ] && echo "$$(pyenv root)/versions/$$v/bin/python3.12" ) )

.PHONY: demo test bench docs venv clean

$(PY):
	@test -n "$(PYTHON312)" || (echo "python3.12 not found: install Python 3.12" >&2; exit 1)
	$(PYTHON312) -m venv $(VENV)

$(STAMP): $(PY) pyproject.toml
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/jaxpalp demo

test: $(STAMP)
	@# the live view's browser tests (tests/test_view.py) need Debian's chromium
	@command -v chromium >/dev/null 2>&1 || (apt-get update -qq && \
		DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null) || \
		echo "make test: could not install chromium; the browser tests will be skipped" >&2
	$(VENV)/bin/ruff check .
	@# the documentation site (mkdocs.yml): warnings are errors, so a dead link or a
	@# docstring that does not parse fails the test
	NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs build --strict
	$(PY) -m pytest -n 2 --dist worksteal -q

# the documentation site, served with live reload on 127.0.0.1:8000
docs: $(STAMP)
	NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs serve

bench: $(STAMP)
	$(PY) benchmarks/run_all.py

clean:
	rm -rf $(VENV) build site *.egg-info
