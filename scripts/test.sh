#!/usr/bin/env bash
# The project's whole test suite: every crate, the training crate with libtorch, and the Python bridge
# against the real HighwayEnv. Installs what it needs into ~/.cache/spikedrive (reused when present).
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup-system.sh
eval "$(scripts/setup-libtorch.sh)"
export SPIKEDRIVE_PYTHON=$(scripts/setup-python.sh)
cargo test --workspace --all-features
