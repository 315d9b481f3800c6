#!/usr/bin/env bash
# Install the Debian/Ubuntu packages facelab's GUI, 3-D view, audio and tests need, when missing.
# As root it runs apt-get; with sudo it uses sudo; otherwise it prints the exact command and fails.
set -euo pipefail
PKGS="xvfb xauth libxkbcommon-x11-0 libxcb-cursor0 libxcb-icccm4 libxcb-keysyms1 libxcb-image0
libxcb-render-util0 libxcb-shape0 libxcb-xinerama0 libxcb-xinput0 libxcb-randr0 libxcb-xfixes0
libxcb-sync1 libxcb-xkb1 libegl1 libgl1 libgl1-mesa-dri libosmesa6 libglib2.0-0 libdbus-1-3
libfontconfig1 fonts-dejavu-core libportaudio2 libsndfile1"
if ! command -v dpkg-query >/dev/null 2>&1; then
  echo "facelab: not a Debian/Ubuntu system; install the equivalents of: $PKGS" >&2
  exit 0
fi
missing=()
for p in $PKGS; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
[ ${#missing[@]} -eq 0 ] && exit 0
cmd="apt-get install -y --no-install-recommends ${missing[*]}"
if [ "$(id -u)" -eq 0 ]; then
  echo "facelab: installing system packages: ${missing[*]}"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq && apt-get install -y -qq --no-install-recommends "${missing[@]}"
elif command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null; then
  echo "facelab: installing system packages with sudo: ${missing[*]}"
  sudo DEBIAN_FRONTEND=noninteractive apt-get update -qq
  sudo DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}"
else
  echo "facelab: these system packages are missing; install them with:" >&2
  echo "  sudo apt-get update && sudo $cmd" >&2
  exit 1
fi
