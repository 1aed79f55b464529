#!/usr/bin/env bash
# Creates the virtual environment and installs everything the project needs, on a fresh machine:
# the system library Open3D needs and Debian's chromium, torch==2.13.0 first (an exact pin takes the CPU
# build; a looser one pulls a multi-GB CUDA build), then the project with its dev extras.
set -euo pipefail
venv=${1:-.venv}

# System packages: libusb-1.0-0 for Open3D; Debian's chromium for the console's browser tests (Playwright
# drives it; `playwright install` cannot download a browser here); gdal-bin, whose ogrinfo reads the map's
# GeoJSON and GeoPackage back in the tests.
missing=""
ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0' || missing="$missing libusb-1.0-0"
command -v chromium >/dev/null 2>&1 || missing="$missing chromium"
command -v ogrinfo >/dev/null 2>&1 || missing="$missing gdal-bin"
if [ -n "$missing" ]; then
    echo "setup: installing$missing"
    if [ "$(id -u)" = 0 ]; then sudo=""; else sudo="sudo"; fi
    $sudo apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq $missing
fi

if [ ! -x "$venv/bin/python" ]; then
    python3 -m venv "$venv"
fi
"$venv/bin/python" -m pip install -q --upgrade pip
"$venv/bin/python" -m pip install -q torch==2.13.0
"$venv/bin/python" -m pip install -q -e ".[dev]"
"$venv/bin/python" -c "import open3d, torch; print('setup: torch', torch.__version__, 'open3d', open3d.__version__)"
