#!/usr/bin/env bash
# Runs a test command, keeps its output in a log, and ends with one line summed over every
# test binary: "N passed, N failed, N ignored", then each failed test by name. Exits with the
# command's status. Usage: tools/test-summary.sh LOG COMMAND...
set -uo pipefail
log=$1
shift
mkdir -p "$(dirname "$log")"
"$@" 2>&1 | tee "$log"
status=${PIPESTATUS[0]}
awk '
  /^test result:/ {
    for (i = 1; i <= NF; i++) {
      if ($(i) ~ /^passed;?$/) passed += $(i - 1)
      if ($(i) ~ /^failed;?$/) failed += $(i - 1)
      if ($(i) ~ /^ignored;?$/) ignored += $(i - 1)
    }
  }
  /^test .* \.\.\. FAILED$/ { names = names "\n  " $2 }
  END {
    printf "make test: %d passed, %d failed, %d ignored (log: %s)%s\n", passed, failed, ignored, LOG, names
  }
' LOG="$log" "$log"
exit "$status"
