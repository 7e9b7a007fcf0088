#!/usr/bin/env bash
# Installs Debian's `chromium` when no Chromium is on PATH: the viewer's browser test
# (apps/rhands/tests/view/browser.rs) drives it headless. Needs root (or sudo) and apt-get;
# elsewhere it says what to install and the browser test fails with the same message.
set -euo pipefail
for c in chromium chromium-browser google-chrome; do
    if command -v "$c" >/dev/null 2>&1; then
        exit 0
    fi
done
if ! command -v apt-get >/dev/null 2>&1; then
    echo "setup-chromium: no Chromium and no apt-get here; install Chromium for the viewer's browser test" >&2
    exit 0
fi
sudo=""
if [ "$(id -u)" != "0" ]; then
    if command -v sudo >/dev/null 2>&1; then sudo="sudo -n"; else
        echo "setup-chromium: not root; run 'apt-get install chromium' for the viewer's browser test" >&2
        exit 0
    fi
fi
echo "setup-chromium: installing Debian's chromium (headless, for the viewer's browser test)" >&2
if ! { $sudo apt-get update -qq && DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends chromium >/dev/null; }; then
    echo "setup-chromium: installing chromium failed; the viewer's browser test will fail until it is installed" >&2
fi
