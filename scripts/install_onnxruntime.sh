#!/usr/bin/env bash
# Installs the ONNX Runtime shared library that pickcell loads at run time (`ort` with
# `load-dynamic`) into `.ort/` at the repository root (ignored by git).
#
# The library comes from the PyPI wheel `onnxruntime==1.31.1` (CPU build, manylinux x86_64 or
# aarch64), fetched with pip from the package registry; only
# `onnxruntime/capi/libonnxruntime.so.1.31.1` is unpacked (with the
# `libonnxruntime_providers_*.so` beside it, which the GPU wheel's CUDA and TensorRT
# providers are). Idempotent: when the library is
# already there (an ELF file) from the same wheel, nothing is fetched; asking for another
# wheel (ORT_WHEEL) replaces it.
#
# Usage: scripts/install_onnxruntime.sh [DEST_DIR]    (default: <repo>/.ort)
# Afterwards pickcell finds it on its own (it looks in `.ort/`), or set
#   ORT_DYLIB_PATH=<repo>/.ort/libonnxruntime.so.1.31.1
# For CUDA / TensorRT use the GPU wheel instead: ORT_WHEEL=onnxruntime-gpu scripts/install_onnxruntime.sh
set -euo pipefail

VERSION="1.31.1"
WHEEL="${ORT_WHEEL:-onnxruntime}"
LIB="libonnxruntime.so.${VERSION}"
REPO_ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
DEST="${1:-${REPO_ROOT}/.ort}"

MARKER="${DEST}/INSTALLED_FROM"
if [[ -f "${DEST}/${LIB}" ]] && head -c 4 "${DEST}/${LIB}" | grep -q "ELF" \
    && [[ "$(cat "${MARKER}" 2>/dev/null)" == "${WHEEL}==${VERSION}" ]]; then
    echo "onnxruntime ${VERSION} (${WHEEL}) already installed: ${DEST}/${LIB}"
    exit 0
fi

PIP="${PIP:-}"
if [[ -z "${PIP}" ]]; then
    if command -v pip3 >/dev/null 2>&1; then PIP=pip3
    elif command -v pip >/dev/null 2>&1; then PIP=pip
    else PIP="python3 -m pip"; fi
fi

TMP="$(mktemp -d)"
trap 'rm -rf "${TMP}"' EXIT

echo "fetching ${WHEEL}==${VERSION} from PyPI with ${PIP}"
${PIP} download --no-deps --only-binary=:all: "${WHEEL}==${VERSION}" -d "${TMP}" >"${TMP}/pip.log" 2>&1 || {
    cat "${TMP}/pip.log" >&2
    echo "error: pip could not download ${WHEEL}==${VERSION}" >&2
    exit 1
}
WHL="$(ls "${TMP}"/*.whl | head -n 1)"

mkdir -p "${DEST}"
python3 - "${WHL}" "${DEST}" "${LIB}" <<'PY'
import sys, zipfile, os, shutil
whl, dest, lib = sys.argv[1], sys.argv[2], sys.argv[3]
with zipfile.ZipFile(whl) as z:
    names = [n for n in z.namelist() if n.startswith("onnxruntime/capi/") and
             (n.endswith("/" + lib) or "/libonnxruntime_providers_" in n)]
    if not any(n.endswith("/" + lib) for n in names):
        sys.exit(f"error: {whl} has no onnxruntime/capi/{lib}")
    for n in names:
        target = os.path.join(dest, os.path.basename(n))
        tmp = target + ".part"
        with z.open(n) as src, open(tmp, "wb") as out:
            shutil.copyfileobj(src, out)
        os.replace(tmp, target)
        print("installed", target)
PY
ln -sf "${LIB}" "${DEST}/libonnxruntime.so"
echo "${WHEEL}==${VERSION}" > "${MARKER}"
echo "done: ${DEST}/${LIB}"
