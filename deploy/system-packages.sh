#!/usr/bin/env bash
# Installs the shared libraries the stack needs when they are missing (Debian/Ubuntu):
# Open3D will not import without libusb-1.0, libGL, libEGL and libgomp.
set -euo pipefail
declare -A libs=([libusb-1.0.so.0]=libusb-1.0-0 [libGL.so.1]=libgl1 [libEGL.so.1]=libegl1 [libgomp.so.1]=libgomp1)
missing=()
for lib in "${!libs[@]}"; do
  ldconfig -p | grep -q "$lib" || missing+=("${libs[$lib]}")
done
[ ${#missing[@]} -eq 0 ] && exit 0
echo "installing system packages: ${missing[*]}"
sudo=""
[ "$(id -u)" -eq 0 ] || sudo="sudo"
export DEBIAN_FRONTEND=noninteractive
$sudo apt-get update -qq
$sudo apt-get install -y -qq --no-install-recommends "${missing[@]}"
