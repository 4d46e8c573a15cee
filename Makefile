# Two commands on a fresh clone: `make demo` and `make test`. Both create .venv when missing.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# The Khronos glTF-Validator (npm), for the glTF export tests; they skip with a reason without it.
GLTF_VALIDATOR := gltf-validator@2.0.0-dev.3.10

.PHONY: demo test bench clean

$(STAMP): pyproject.toml examples/rigraph-noise-method/pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -qq --upgrade pip setuptools wheel
	$(BIN)/python -m pip install -qq -e '.[test]'
	$(BIN)/python -m pip install -qq -e examples/rigraph-noise-method
	if command -v npm >/dev/null 2>&1; then \
	  npm install --silent --no-audit --no-fund --prefix $(VENV)/node $(GLTF_VALIDATOR) \
	    || echo "npm could not install $(GLTF_VALIDATOR): the glTF validation tests will be skipped"; \
	else echo "npm not found: the glTF validation tests will be skipped"; fi
	@# headless Chromium for the viewer's browser test; skipped where apt-get is not there or fails
	command -v chromium >/dev/null || ! command -v apt-get >/dev/null || \
	  (DEBIAN_FRONTEND=noninteractive apt-get install -y -q chromium >/dev/null 2>&1 || (apt-get update -q >/dev/null 2>&1 && \
	   DEBIAN_FRONTEND=noninteractive apt-get install -y -q chromium >/dev/null 2>&1)) || echo "chromium not installed: its test will skip"
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/python examples/demo.py

test: $(STAMP)
	$(BIN)/python -m pytest -q -n 2 --dist loadfile

bench: $(STAMP)
	for script in benchmarks/bench_*.py; do $(BIN)/python $$script || exit 1; done

clean:
	rm -rf out .pytest_cache
