#!/usr/bin/env bash
# Test dependencies outside PyPI, idempotent; apt-get runs only for what is missing:
#   - Debian's chromium for the browser tests (tests/test_ui_browser.py, through Playwright;
#     never `playwright install`, which downloads another browser),
#   - iproute2 and iptables for the multi-host tests in network namespaces
#     (tests/test_netns_teleop.py: `ip netns`, veth links, packet loss with iptables).
#   - a C compiler for the clock-skew library of tests/test_netns_clock_skew.py
#     (tests/support/clock_skew.c, built on first use; Debian's libfaketime 0.9.10 breaks
#     Python 3.11's time.sleep, wolfcw/libfaketime#426).
# Tests whose tool is still missing skip with the reason.
set -euo pipefail
declare -A NEED=([/usr/bin/chromium]=chromium [/usr/share/fonts/truetype/liberation]=fonts-liberation [ip]=iproute2 [iptables]=iptables [cc]=gcc [/usr/include/stdio.h]=libc6-dev)
missing=()
for tool in "${!NEED[@]}"; do
    if [ "${tool:0:1}" = "/" ]; then [ -e "$tool" ] && continue
    else command -v "$tool" >/dev/null 2>&1 && continue; fi
    missing+=("${NEED[$tool]}")
done
if [ ${#missing[@]} -eq 0 ]; then
    echo "test tools present: chromium, fonts-liberation, iproute2, iptables, gcc, libc6-dev"
    exit 0
fi
if ! command -v apt-get >/dev/null 2>&1; then
    echo "missing ${missing[*]} and no apt-get: install them by hand (the tests that need them skip)" >&2
    exit 0
fi
SUDO=""
if [ "$(id -u)" -ne 0 ]; then
    if command -v sudo >/dev/null 2>&1; then SUDO="sudo"; else
        echo "need root to apt-get install ${missing[*]}; run: sudo $0 (the tests that need them skip)" >&2
        exit 0
    fi
fi
export DEBIAN_FRONTEND=noninteractive
echo "installing ${missing[*]} with apt-get"
$SUDO apt-get update -q
$SUDO apt-get install -y -q --no-install-recommends "${missing[@]}"
