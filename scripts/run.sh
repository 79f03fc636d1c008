#!/usr/bin/env bash
# The main job, set-up included. Until the study server lands this reproduces the paper's Figure 1.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/bootstrap.sh
exec .venv/bin/ioda figure1 --out "${1:-out/figure1}" --episodes "${EPISODES:-200}"
