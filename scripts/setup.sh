#!/usr/bin/env bash
# Installs the Debian 12 packages hasel-shoulder needs. Idempotent: when every package is already
# installed it only runs dpkg-query and exits, so test.sh and run.sh can call it every time.
set -euo pipefail

PACKAGES=(
  # toolchain
  build-essential cmake ninja-build pkg-config git openssl
  # C++ libraries
  libeigen3-dev libboost-dev libyaml-cpp-dev nlohmann-json3-dev libspdlog-dev libfmt-dev libcli11-dev
  libtinyxml2-dev
  # clang: the libFuzzer targets and the ASan+UBSan build CI runs (scripts/test.sh --asan)
  clang libclang-rt-dev
  # gRPC and protobuf (C++ and the code generators)
  libgrpc++-dev libprotobuf-dev protobuf-compiler protobuf-compiler-grpc
  # tests and benchmarks
  libgtest-dev libgmock-dev googletest libbenchmark-dev
  # Python clients, plotting and their tests (Debian's packages belong to /usr/bin/python3);
  # h5py for a run's HDF5 export, pandas so the tests cover record()/load_run()'s DataFrames (the
  # package works without it, and its tests hide it to check so); python3-venv for `pip install`
  python3 python3-grpcio python3-protobuf python3-numpy python3-matplotlib python3-pytest python3-h5py
  python3-pandas python3-venv
  # the web console: OpenSSL for its TLS, Node.js and npm for its browser side (uPlot) and its
  # browser tests (playwright-core driving Debian's chromium; no browser is downloaded)
  libssl-dev nodejs chromium
)

# The web console's npm packages, from its committed lockfile (clients/web/package-lock.json),
# into clients/web/node_modules. Again only when the lockfile changed since the last install.
npm_install() {
  local web
  web="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)/clients/web"
  if [[ ! -f "$web/node_modules/.package-lock.json" || "$web/package-lock.json" -nt "$web/node_modules/.package-lock.json" ]]; then
    echo "setup: npm ci in clients/web (uPlot, playwright-core)"
    (cd "$web" && npm ci --no-audit --no-fund --loglevel=error)
  fi
}

# npm: Debian's package, unless this machine's Node.js brought its own (NodeSource's nodejs
# includes npm, and conflicts with Debian's).
command -v npm >/dev/null 2>&1 || PACKAGES+=(npm)

missing=()
for p in "${PACKAGES[@]}"; do
  status=$(dpkg-query -W -f='${Status}' "$p" 2>/dev/null || true)
  [[ "$status" == "install ok installed" ]] || missing+=("$p")
done

if [[ ${#missing[@]} -eq 0 ]]; then
  npm_install
  exit 0
fi

echo "setup: installing ${missing[*]}"
SUDO=""
if [[ $(id -u) -ne 0 ]]; then SUDO="sudo"; fi
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
npm_install
