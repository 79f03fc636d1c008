#!/usr/bin/env bash
# The whole test suite, set-up included: venv, pinned dependencies, lint, then pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/bootstrap.sh
# The browser tests drive Debian's Chromium through Playwright (playwright install cannot download one here).
if [ ! -x /usr/bin/chromium ] && command -v apt-get >/dev/null && [ "$(id -u)" = 0 ]; then
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null
fi
# PostgreSQL tests use this server when it answers; they skip, saying so, when none is reachable.
export IODA_TEST_POSTGRES_URL=${IODA_TEST_POSTGRES_URL:-postgresql+psycopg://postgres@127.0.0.1:5432/test}
.venv/bin/ruff check .
.venv/bin/python -m pytest "$@"
