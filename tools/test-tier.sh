#!/usr/bin/env bash
# Runs one tier of the tests on the binaries of the `checked` profile (the Makefile builds
# them first and points ROBOTCELL_BIN_DIR at them):
#   fast   every test not marked #[ignore = "long tier: ..."]   (make test)
#   long   the tests so marked                                 (make test-long)
# With cargo-nextest when it is installed (.config/nextest.toml: simulated runs overlap,
# real-time tests run alone), else with cargo test. The last line sums the tier.
# Usage: tools/test-tier.sh fast|long
set -euo pipefail
cd "$(dirname "$0")/.."
tier=${1:?usage: tools/test-tier.sh fast|long}
cargo=${CARGO:-cargo}
case $tier in
fast) label="make test" nextest=(--profile default) libtest=() ;;
long) label="make test-long" nextest=(--profile long --run-ignored only) libtest=(-- --ignored) ;;
*) echo "test-tier: no tier '$tier' (fast or long)" >&2; exit 2 ;;
esac
start=$SECONDS
if $cargo nextest --version >/dev/null 2>&1; then
    run=($cargo nextest run --cargo-profile checked --workspace --no-fail-fast "${nextest[@]}")
else
    echo "test-tier: cargo-nextest is not installed; running cargo test (one test binary at a time)"
    run=($cargo test --profile checked --workspace --no-fail-fast "${libtest[@]}")
fi
status=0
./tools/test-summary.sh "target/test-$tier.log" "$label" "${run[@]}" || status=$?
echo "test-tier: the $tier tier took $((SECONDS - start)) s"
exit $status
