#!/usr/bin/env bash
# Builds the Debian package from binaries already built in target/PROFILE (release for
# `make deb`; the long tier's systemd test packages its checked build):
#   target/debian/robotcell_VERSION_amd64.deb and robotcell-dbgsym_VERSION_amd64.ddeb
# The man pages come from each binary's own clap definitions (`BINARY --man-pages DIR`), the
# rest from deploy/ (tools/cell/Cargo.toml, [package.metadata.deb]). Installs cargo-deb
# (crates.io) if it is missing; dpkg-dev (dpkg-shlibdeps, for Depends) and lintian come from
# tools/install-deps.sh deb. Ends with lintian's verdict on the package.
set -euo pipefail
profile=${1:-release}
cd "$(dirname "$0")/.."
bin=target/$profile
cargo_deb_version=3.8.0

if ! cargo deb --version >/dev/null 2>&1; then
    echo "make-deb: installing cargo-deb $cargo_deb_version from crates.io"
    cargo install --locked cargo-deb --version "$cargo_deb_version"
fi

man=target/man
rm -rf "$man"
mkdir -p "$man"
for b in "$bin"/cell "$bin"/cell-*; do
    [[ $b == *.d ]] && continue
    "$b" --man-pages "$man" >/dev/null
done
gzip -9n "$man"/*.1
echo "make-deb: $(ls "$man" | wc -l) man pages"

cargo deb -p cell --no-build --profile "$profile" --dbgsym --output target/debian/
for f in target/debian/robotcell_*.deb target/debian/robotcell-dbgsym_*.ddeb; do
    [ -f "$f" ] && echo "make-deb: $f $(du -h "$f" | cut -f1)"
done
if command -v lintian >/dev/null 2>&1; then
    # Exit status 0 unless lintian finds errors; warnings are listed, not fatal.
    lintian --fail-on error --info target/debian/robotcell_*.deb
fi
