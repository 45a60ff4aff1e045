#!/usr/bin/env bash
# Fetches the ONNX Runtime shared library from the PyPI wheel onnxruntime==1.31.1 (the only
# registry these machines reach; ort's own download-binaries would fail) into
# third_party/onnxruntime/. Idempotent. Prints the library path.
set -euo pipefail
cd "$(dirname "$0")/.."

version=1.31.1
dest=third_party/onnxruntime
lib="$dest/libonnxruntime.so.$version"
if [ ! -f "$lib" ]; then
    tmp=$(mktemp -d)
    trap 'rm -rf "$tmp"' EXIT
    python3 -m pip download --quiet --no-deps --only-binary=:all: \
        --python-version 3.11 --platform manylinux_2_28_x86_64 \
        "onnxruntime==$version" -d "$tmp" >&2
    wheel=$(ls "$tmp"/onnxruntime-*.whl)
    mkdir -p "$dest"
    python3 - "$wheel" "$dest" <<'PY'
import sys, zipfile
wheel, dest = sys.argv[1], sys.argv[2]
with zipfile.ZipFile(wheel) as z:
    for name in z.namelist():
        base = name.rsplit("/", 1)[-1]
        if name.startswith("onnxruntime/capi/") and base.startswith("libonnxruntime"):
            with open(f"{dest}/{base}", "wb") as f:
                f.write(z.read(name))
PY
fi
echo "$PWD/$lib"
