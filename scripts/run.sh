#!/usr/bin/env bash
# The main job, set-up included: the study platform on the embedded SQLite database.
# Without ADMIN_TOKEN in the environment (or .env) it starts in dev mode and prints a generated token.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/bootstrap.sh
if [ -z "${ADMIN_TOKEN:-}" ] && ! grep -qsE '^ADMIN_TOKEN=.+' .env; then
  exec .venv/bin/ioda serve --dev "$@"
fi
exec .venv/bin/ioda serve "$@"
