#!/usr/bin/env bash
# Set up (if needed), run the linter, then the test suite on every core (pytest-xdist, one
# worker per core up to 8; tests that share a fixture built once per module run on one
# worker: --dist loadgroup with the groups of tests/conftest.py).
# Quick tier for the inner loop: `scripts/test.sh --quick` runs the tests not marked slow
# (-m "not slow"; about 1.5 min on 2 cores once numba's cache is warm). Other arguments go to
# pytest, e.g. `scripts/test.sh --quick tests/test_force.py` or `scripts/test.sh -n 0`.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
# The OpenIGTLink tests build the reference library's example programs (g++) and run them in a
# loopback-only network namespace (ip): install Debian's libopenigtlink-dev and
# openigtlink-examples when running as root and anything is missing.
if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1 \
   && ! { [ -d /usr/include/openigtlink ] && [ -d /usr/share/doc/openigtlink-examples/examples ] \
          && command -v g++ >/dev/null 2>&1 && command -v ip >/dev/null 2>&1; }; then
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libopenigtlink-dev openigtlink-examples g++ \
    iproute2 >/dev/null
fi
.venv/bin/ruff check .
tier=()
if [ "${1:-}" = "--quick" ]; then
  shift
  tier=(-m "not slow")
fi
workers=$(nproc)
workers=$((workers > 8 ? 8 : workers))
.venv/bin/python -m pytest -q -n "$workers" --dist loadgroup "${tier[@]}" "$@"
