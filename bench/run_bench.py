"""Thin wrapper kept for old habits: the benchmarks are ``cadless bench`` (src/cadless/benchmark.py).

Usage: .venv/bin/python bench/run_bench.py [cadless bench options]  (same as `.venv/bin/cadless bench`)
"""

from __future__ import annotations

import sys

from cadless.benchmark import main

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
