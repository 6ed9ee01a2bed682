#!/usr/bin/env bash
# Run every benchmark once, one at a time (they use all cores). Pass --quick for a
# small teacher set. Usage: bench/run_all.sh [--quick]
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-.venv/bin/python}
N=45000
[[ "${1:-}" == "--quick" ]] && N=2000
"$PY" bench/bench_map.py
"$PY" bench/bench_bfs.py
"$PY" bench/bench_plan.py
"$PY" bench/bench_teacher.py --n "$N"
"$PY" bench/bench_recurrent.py
