#!/usr/bin/env bash
# Installs perron's build and run dependencies from Debian's packages (Debian 12).
set -euo pipefail
packages=(
  build-essential cmake git
  libeigen3-dev libspectra-dev libsundials-dev libsuitesparse-dev libtomlplusplus-dev nlohmann-json3-dev
  libcli11-dev libfmt-dev libgtest-dev librapidcheck-dev libbenchmark-dev
  python3 python3-dev python3-matplotlib python3-numpy python3-scipy python3-networkx python3-pytest
  libzmq3-dev cppzmq-dev libmodbus-dev pybind11-dev
)
missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ "${#missing[@]}" -gt 0 ]; then
  sudo_cmd=""
  [ "$(id -u)" -eq 0 ] || sudo_cmd="sudo"
  $sudo_cmd apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo_cmd apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi
