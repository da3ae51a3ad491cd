#!/usr/bin/env bash
# Python test tooling (never a runtime dependency): the real HighwayEnv and iceoryx2's Python bindings,
# in a virtual environment in ~/.cache/spikedrive, reused when present. Prints the interpreter's path.
set -euo pipefail
CACHE=${SPIKEDRIVE_CACHE:-$HOME/.cache/spikedrive}
VENV=$CACHE/pyenv-highway-1.12.1
REQS="highway-env==1.12.1 gymnasium==1.4.0 numpy==2.4.6 pygame-ce==2.5.8 iceoryx2==0.10.0"
if ! "$VENV/bin/python" -c "import highway_env, iceoryx2" 2>/dev/null; then
    mkdir -p "$CACHE"
    python3 -m venv "$VENV" >&2
    "$VENV/bin/pip" install --quiet --progress-bar off $REQS >&2
fi
echo "$VENV/bin/python"
