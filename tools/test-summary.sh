#!/usr/bin/env bash
# Runs a test command, keeps its output in a log, and ends with one line summed over every
# test binary: "N passed, N failed, N ignored", then each failed test by name. Reads both
# `cargo test`'s and cargo-nextest's output. Exits with the command's status.
# Usage: tools/test-summary.sh LOG LABEL COMMAND...
set -uo pipefail
log=$1
label=$2
shift 2
mkdir -p "$(dirname "$log")"
"$@" 2>&1 | tee "$log"
status=${PIPESTATUS[0]}
awk '
  function count(word,   i) {
    for (i = 2; i <= NF; i++) if ($(i) ~ ("^" word "[;,]?$")) return $(i - 1)
    return 0
  }
  # cargo test: one result line per test binary.
  /^test result:/ { passed += count("passed"); failed += count("failed"); ignored += count("ignored") }
  /^test .* \.\.\. FAILED$/ { names = names "\n  " $2 }
  # cargo-nextest: one summary line for the whole run, then the failures by name.
  /^ *Summary \[.*tests? run:/ {
    nextest = 1
    passed = count("passed"); failed = count("failed") + count("out"); ignored = count("skipped")
  }
  nextest && /^ *(FAIL|TIMEOUT|SIGSEGV|SIGABRT|ABORT) \[/ { names = names "\n  " $(NF - 1) " " $NF }
  END {
    printf "%s: %d passed, %d failed, %d ignored (log: %s)%s\n", LABEL, passed, failed, ignored, LOG, names
  }
' LOG="$log" LABEL="$label" "$log"
exit "$status"
