#!/usr/bin/env bash
# Installs what the tests need besides Rust crates, on a fresh machine, idempotently:
#  - the ONNX Runtime shared library (from the PyPI wheel onnxruntime==1.31.1) into .ort/
#  - Python packages for the peer checks: onnx (builds the small test graphs), onnxruntime
#    (the Python reference the ONNX tests compare with), ur-rtde==1.6.5 (drives the simulated
#    controller with SDU's real client).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install_onnxruntime.sh
python3 -m pip install --quiet --disable-pip-version-check \
  "onnx==1.23.2" "onnxruntime==1.31.1" "ur-rtde==1.6.5" "numpy<3"
