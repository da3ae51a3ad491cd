#!/usr/bin/env bash
# System packages the build and the pictures need (Debian/Ubuntu): fontconfig's headers to build
# plotters' text support, a sans-serif font to draw text in PNG pictures. Installs only what is missing;
# needs root (CI runs as root on a fresh machine).
set -euo pipefail
packages=(pkg-config libfontconfig1-dev fonts-dejavu-core)
missing=()
for p in "${packages[@]}"; do
  dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p")
done
if ((${#missing[@]})); then
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}" >/dev/null
fi
