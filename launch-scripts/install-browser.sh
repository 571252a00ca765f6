#!/usr/bin/env sh
# Installs what the dashboard's browser test needs: Debian's Chromium and its WebDriver
# (chromedriver), with apt. Run as root (sudo); does nothing when both are on the PATH.
set -eu
if command -v chromium >/dev/null 2>&1 && command -v chromedriver >/dev/null 2>&1; then
  echo "chromium and chromedriver are installed"
  exit 0
fi
apt-get update -qq
DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium chromium-driver
chromium --version
chromedriver --version
