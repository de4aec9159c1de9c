# cadless: `make demo` and `make test` each set everything up on a fresh machine.
VENV := .venv
STAMP := $(VENV)/.installed

.PHONY: demo test bench fuzz setup clean

$(STAMP): pyproject.toml scripts/setup.sh
	bash scripts/setup.sh

setup: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/cadless demo --overwrite

test: $(STAMP)  # two workers (pytest-xdist), a test file per worker so module fixtures are built once
	$(VENV)/bin/python -m pytest -n 2 --dist loadfile

bench: $(STAMP)
	bash bench/setup_baseline_env.sh
	$(VENV)/bin/python -m compileall -q src/cadless >/dev/null  # start-up time is measured: no stale bytecode
	$(VENV)/bin/cadless bench
	$(VENV)/bin/python -m cadless.fuzz --cases 1000 --work bench/out/fuzz --report docs/fuzzing.md

fuzz: $(STAMP)  # new random inputs for the readers' property tests (the suite runs a fixed set)
	CADLESS_FUZZ_EXAMPLES=3000 $(VENV)/bin/python -m pytest -q -p no:cacheprovider tests/test_fuzz_readers.py

clean:
	rm -rf demo-out demo-out-scan bench/out .pytest_cache
