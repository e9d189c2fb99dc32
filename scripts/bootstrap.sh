#!/usr/bin/env bash
# Installs the Debian 12 packages scanclean needs to build, test and run its demo.
# Idempotent: packages already present are not touched, and nothing runs when all are there.
set -euo pipefail

packages=(
  # toolchain
  build-essential cmake ninja-build pkg-config clang clang-format libclang-rt-14-dev git
  # wire API and service
  libgrpc++-dev protobuf-compiler-grpc libprotobuf-dev protobuf-compiler libabsl-dev
  # geometry and volume
  libeigen3-dev libnanoflann-dev libopenvdb-dev libboost-iostreams-dev libtbb-dev
  # storage, logging, formats, command line
  libsqlite3-dev libspdlog-dev liblzf-dev libcli11-dev nlohmann-json3-dev libfast-float-dev
  libpng-dev libxxhash-dev
  # the metrics endpoint (HTTP)
  libcpp-httplib-dev
  # the viewer (GLFW, OpenGL, Dear ImGui) and its headless tests (Xvfb, Mesa's llvmpipe)
  libglfw3-dev libimgui-dev libgl-dev xvfb xauth libgl1-mesa-dri
  # tests and benchmarks (openssl makes the TLS test certificates at test time)
  libgtest-dev libgmock-dev libbenchmark-dev python3 python3-grpcio python3-protobuf openssl
  # the metrics endpoint in the documentation's commands
  curl
  # independent readers for the file format round trips (tests/core/io/roundtrip_matrix_test.py)
  python3-numpy python3-open3d
)

missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done

if [ ${#missing[@]} -eq 0 ]; then
  exit 0
fi

echo "bootstrap: installing ${missing[*]}" >&2
sudo_cmd=()
if [ "$(id -u)" != 0 ]; then sudo_cmd=(sudo); fi
export DEBIAN_FRONTEND=noninteractive
"${sudo_cmd[@]}" apt-get update -qq
"${sudo_cmd[@]}" apt-get install -y -qq --no-install-recommends "${missing[@]}"
