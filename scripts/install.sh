#!/usr/bin/env bash
# Installs everything optistrain needs on a Debian 12 machine, idempotently:
#   system packages (compiler, CMake, Eigen, Ceres; with --dev also GoogleTest and Google Benchmark),
#   a virtual environment in .venv, and the package itself (with --dev: the test, bench, docs and
#   dist extras: pytest, benchmark tools, Sphinx, and the wheel tools build/auditwheel/patchelf).
# Usage: bash scripts/install.sh [--dev]
set -euo pipefail
cd "$(dirname "$0")/.."

dev=0
[[ "${1:-}" == "--dev" ]] && dev=1

packages=(g++ cmake ninja-build libeigen3-dev libceres-dev)
(( dev )) && packages+=(libgtest-dev libbenchmark-dev chromium ccache)  # chromium: browser tests; ccache: the wheel builds
missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if (( ${#missing[@]} )); then
  echo "installing system packages: ${missing[*]}"
  sudo_cmd=""
  [[ $(id -u) -ne 0 ]] && sudo_cmd="sudo"
  $sudo_cmd apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo_cmd apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi

python=${PYTHON:-python3}
[[ -x .venv/bin/python ]] || "$python" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip >/dev/null
extras=""
(( dev )) && extras="[test,bench,docs,dist]"
echo "building and installing optistrain${extras} into .venv"
.venv/bin/python -m pip install -q ".${extras}"
