#!/usr/bin/env bash
# Set up ulc_teleop on a fresh Debian machine: system packages, a Python 3.12
# virtual environment in .venv, the pinned dependency set, and the package.
#   scripts/setup.sh          runtime
#   scripts/setup.sh --test   runtime + test extras (pytest, headless Chromium)
set -euo pipefail
cd "$(dirname "$0")/.."

want_tests=0
[[ "${1:-}" == "--test" ]] && want_tests=1

system_packages=(libegl1 libegl-mesa0 libgl1 libosmesa6 ffmpeg)
(( want_tests )) && system_packages+=(chromium openssl)  # openssl: the tests make the VR page's TLS certificate
missing=()
for pkg in "${system_packages[@]}"; do
    dpkg -s "$pkg" >/dev/null 2>&1 || missing+=("$pkg")
done
if (( ${#missing[@]} )); then
    echo "setup: installing system packages: ${missing[*]}"
    SUDO=""; [[ $(id -u) -ne 0 ]] && SUDO=sudo
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

find_python312() {
    for candidate in python3.12 "$(command -v pyenv >/dev/null && PYENV_VERSION=3.12 pyenv which python 2>/dev/null)" \
                     "$(ls -d "$HOME"/.pyenv/versions/3.12*/bin/python 2>/dev/null | tail -n1)"; do
        [[ -n "$candidate" ]] && "$candidate" -c 'import sys; assert sys.version_info[:2] == (3, 12)' 2>/dev/null && { echo "$candidate"; return; }
    done
    echo "setup: no Python 3.12 interpreter found (install python3.12 or pyenv 3.12)" >&2
    exit 1
}

# A .venv from an older Python, or one a failed run left without pip, is made again.
if ! .venv/bin/python -c 'import pip, sys; assert sys.version_info[:2] == (3, 12)' 2>/dev/null; then
    python312=$(find_python312) || exit 1
    rm -rf .venv
    "$python312" -m venv .venv
fi
extras=""
(( want_tests )) && extras="[test]"
.venv/bin/python -m pip install -q --disable-pip-version-check -c constraints.txt -e ".${extras}"
# The published G1 locomotion policy for the decoupled baseline ships in this
# package; only its model files are used, so its runtime dependencies are not.
.venv/bin/python -m pip install -q --disable-pip-version-check --no-deps holosoma-inference==0.1.3
echo "setup: ready (.venv, $(.venv/bin/python --version))"
