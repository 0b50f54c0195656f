#!/usr/bin/env bash
# Installs the system packages robotcell builds against, if they are missing:
# OpenCV (libopencv-dev), clang/libclang (for the opencv crate's binding generator),
# systemd-analyze (the unit tests verify deploy/systemd) and tmux (the test of `cell top`'s
# terminal UI drives it in a tmux pane), and the PyPI `mcap` reader that
# tools/recorder/validate_mcap.py uses (CI and tests/bridge_remote_recorder.rs run it), in a
# venv of its own at target/pyenv: a stock Debian 12 python3 refuses pip installs outside one
# (PEP 668). Debian 12; runs apt-get as root, or through sudo. Groups of optional packages
# follow as arguments (see below).
set -euo pipefail

missing=()
install_mdbook=0
pkg-config --exists opencv4 2>/dev/null || missing+=(libopencv-dev)
command -v clang >/dev/null 2>&1 || missing+=(clang)
ls /usr/lib/llvm-*/lib/libclang*.so* >/dev/null 2>&1 || missing+=(libclang-dev)
command -v pkg-config >/dev/null 2>&1 || missing+=(pkg-config)
command -v systemd-analyze >/dev/null 2>&1 || missing+=(systemd)
command -v tmux >/dev/null 2>&1 || missing+=(tmux)
command -v python3 >/dev/null 2>&1 || missing+=(python3)
python3 -c 'import ensurepip, venv' 2>/dev/null || missing+=(python3-venv)
# `install-deps.sh deb`: what `make deb` needs besides the build (dpkg-shlibdeps computes the
# package's Depends; lintian checks it). `install-deps.sh nspawn`: what the long tier's test
# under a real systemd needs (a Debian 12 tree booted with systemd-nspawn). `install-deps.sh
# docs`: mdBook for `make docs`, from crates.io into target/tools (Debian 12 has no package).
for group in "$@"; do
    case $group in
    deb)
        command -v dpkg-shlibdeps >/dev/null 2>&1 || missing+=(dpkg-dev)
        command -v lintian >/dev/null 2>&1 || missing+=(lintian)
        command -v objcopy >/dev/null 2>&1 || missing+=(binutils)
        ;;
    nspawn)
        command -v systemd-nspawn >/dev/null 2>&1 || missing+=(systemd-container)
        command -v debootstrap >/dev/null 2>&1 || missing+=(debootstrap)
        ;;
    docs)
        install_mdbook=1
        ;;
    *)
        echo "install-deps: unknown group $group (deb, nspawn, docs)" >&2
        exit 2
        ;;
    esac
done

cd "$(dirname "$0")/.."
pyenv=target/pyenv
install_mcap() {
    "$pyenv/bin/python3" -c 'import mcap' 2>/dev/null && return 0
    echo "install-deps: installing the PyPI mcap reader in $pyenv"
    python3 -m venv "$pyenv"
    "$pyenv/bin/python3" -m pip install --quiet --disable-pip-version-check mcap
}

# The version is pinned so the book builds the same everywhere.
MDBOOK_VERSION=0.5.4
install_tools() {
    install_mcap
    [ "$install_mdbook" -eq 1 ] || return 0
    if ! target/tools/bin/mdbook --version 2>/dev/null | grep -q "v$MDBOOK_VERSION"; then
        echo "install-deps: installing mdBook $MDBOOK_VERSION in target/tools (a minute or two)"
        cargo install --quiet --locked --no-default-features --version "$MDBOOK_VERSION" \
            --root target/tools mdbook
    fi
}

if [ ${#missing[@]} -eq 0 ]; then
    install_tools
    exit 0
fi
echo "install-deps: installing ${missing[*]}"
sudo=""
if [ "$(id -u)" -ne 0 ]; then
    sudo="sudo"
fi
export DEBIAN_FRONTEND=noninteractive
$sudo apt-get update -qq
$sudo apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
install_tools
