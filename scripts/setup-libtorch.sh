#!/usr/bin/env bash
# Installs libtorch for the training crate (tch 0.26 pins libtorch 2.13) from the PyPI torch==2.13.0
# wheel into a virtual environment in a cache outside the clone, reused when present.
# Prints the environment variables a build needs; source it: `eval "$(scripts/setup-libtorch.sh)"`.
set -euo pipefail
TORCH_VERSION=2.13.0
CACHE=${SPIKEDRIVE_CACHE:-$HOME/.cache/spikedrive}
VENV=$CACHE/torch-$TORCH_VERSION
# torch warns on stderr that numpy is absent; tch does not need numpy.
export PYTHONWARNINGS=ignore
if ! "$VENV/bin/python" -c "import torch, sys; sys.exit(torch.__version__.split('+')[0] != '$TORCH_VERSION')" 2>/dev/null; then
    mkdir -p "$CACHE"
    python3 -m venv "$VENV" >&2
    "$VENV/bin/pip" install --quiet --upgrade pip >&2
    # The PyPI wheel for Linux x86-64 is a CUDA build; it trains on CPU too.
    "$VENV/bin/pip" install --progress-bar off "torch==$TORCH_VERSION" >&2
fi
LIBDIR=$("$VENV/bin/python" -c "import torch, os; print(os.path.join(os.path.dirname(torch.__file__), 'lib'))" 2>/dev/null)
echo "export LIBTORCH_USE_PYTORCH=1"
echo "export PATH=$VENV/bin:\$PATH"
# libtorch's own libraries find the CUDA libraries of the nvidia-* wheels through their RPATH
# ($ORIGIN/../../nvidia/*/lib), so only torch/lib itself goes on the loader path.
echo "export LD_LIBRARY_PATH=$LIBDIR\${LD_LIBRARY_PATH:+:\$LD_LIBRARY_PATH}"
