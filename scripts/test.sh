#!/usr/bin/env bash
# The whole test suite, set-up included: venv, pinned dependencies, lint, then pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/bootstrap.sh
# Debian packages the tests use, installed when missing (as root, with apt): the browser tests drive Chromium
# through Playwright (playwright install cannot download one here); the deployment tests run nginx in front of
# the app instances and validate docker-compose.yml with docker-compose, whose `config` needs no Docker engine.
missing=()
[ -x /usr/bin/chromium ] || missing+=(chromium)
[ -x /usr/sbin/nginx ] || missing+=(nginx)
[ -x /usr/bin/docker-compose ] || missing+=(docker-compose)
if [ ${#missing[@]} -gt 0 ] && command -v apt-get >/dev/null && [ "$(id -u)" = 0 ]; then
  { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}" >/dev/null; } ||
    echo "test.sh: could not install ${missing[*]}; the tests that need them skip, saying so" >&2
fi
# PostgreSQL tests use this server when it answers; they skip, saying so, when none is reachable.
export IODA_TEST_POSTGRES_URL=${IODA_TEST_POSTGRES_URL:-postgresql+psycopg://postgres@127.0.0.1:5432/test}
.venv/bin/ruff check .
# Two workers (pytest-xdist), a file per worker at a time and the browser tests together, first (tests/conftest.py;
# --no-loadscope-reorder keeps that order: xdist would start the groups with the most tests first):
# much of the suite waits on real clocks (20 Hz trials, a 30 s time limit, the browser's full study walk).
.venv/bin/python -m pytest -n 2 --dist loadgroup --no-loadscope-reorder "$@"
