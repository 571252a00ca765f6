#!/usr/bin/env sh
# Installs what the dashboard's browser test needs: Debian's Chromium and its WebDriver
# (chromedriver), with apt. Run as root (sudo); does nothing when both are on the PATH.
# Without them the test does not run and says so (with CI=true, as `.ci/run` sets it, it fails).
set -eu
if command -v chromium >/dev/null 2>&1 && command -v chromedriver >/dev/null 2>&1; then
  echo "chromium and chromedriver are installed"
  exit 0
fi
if ! command -v apt-get >/dev/null 2>&1; then
  echo "install-browser.sh: needs apt-get (Debian, Ubuntu); elsewhere install Chromium and its" \
    "driver with the system's package manager (the test runs chromium and chromedriver)" >&2
  exit 2
fi
if [ "$(id -u)" != 0 ]; then
  echo "install-browser.sh: needs root, for apt-get (try sudo)" >&2
  exit 2
fi
apt-get update -qq
DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium chromium-driver
chromium --version
chromedriver --version
