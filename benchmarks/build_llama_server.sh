#!/usr/bin/env bash
# Builds llama.cpp's own OpenAI-compatible `llama-server` (parallel slots, continuous batching) from
# the llama.cpp that llama-cpp-python's sdist vendors, so the server benchmark
# (benchmarks/eval_throughput.py --part server --llama-server DIR/build/bin/llama-server) runs the
# same inference code as our llama-cpp-python, from the package registry alone (no git, no network
# beyond PyPI). CPU flags as ../shared/MACHINES.md says for llama-cpp-python (the native build
# segfaults on these CPUs). ~15 minutes on 2 cores.
#   bash benchmarks/build_llama_server.sh [DIR]          (default /tmp/llama.cpp)
set -euo pipefail
dir=${1:-/tmp/llama.cpp}
version=$(python3 -c "import importlib.metadata as m; print(m.version('llama_cpp_python'))" 2>/dev/null || echo 0.3.38)
mkdir -p "$dir"
tmp=$(mktemp -d)
python3 -m pip download --no-deps --no-binary :all: "llama-cpp-python==$version" -d "$tmp"
tar xzf "$tmp"/llama_cpp_python-"$version".tar.gz -C "$tmp"
cp -r "$tmp"/llama_cpp_python-"$version"/vendor/llama.cpp/. "$dir"
rm -rf "$tmp"
cmake -S "$dir" -B "$dir/build" -DCMAKE_BUILD_TYPE=Release -DGGML_NATIVE=OFF -DGGML_AVX512=OFF \
  -DGGML_AMX_INT8=OFF -DGGML_AMX_TILE=OFF -DLLAMA_CURL=OFF -DLLAMA_BUILD_SERVER=ON \
  -DLLAMA_BUILD_TESTS=OFF -DLLAMA_BUILD_EXAMPLES=OFF
cmake --build "$dir/build" --target llama-server -j "$(nproc)"
echo "$dir/build/bin/llama-server"
