#!/usr/bin/env bash
# Set up (idempotent) and run the whole test suite. Extra arguments go to pytest.
# --fast (first argument): only the fast tier (`-m fast`: known answers and error paths that
# need no renderer fit and no training run; under 2 minutes on 2 cores).
# GL tests run under EGL and OSMesa inside the suite (each in its own subprocess).
set -euo pipefail
cd "$(dirname "$0")/.."
bash tools/setup.sh --test
tier=()
if [ "${1:-}" = "--fast" ]; then
  shift
  tier=(-m fast)
fi
export UGNA_REQUIRE_BACKENDS=1  # a built-in backend that cannot run fails, not skips (tests/conftest.py)
start=$(date +%s)
set +e
.venv/bin/python -m pytest ${tier[@]+"${tier[@]}"} "$@"
rc=$?
set -e
echo "[test] pytest exit code $rc after $(( $(date +%s) - start )) s"
if [ "$rc" -eq 5 ]; then
  echo "[test] pytest collected no tests: that is a failure, not a pass" >&2
  exit 1
fi
exit "$rc"
