#!/usr/bin/env bash
# The soak of tests/tests/multiprocess/soak.rs for DURATION seconds (default 3600): the simulated system
# must not grow (RSS < 1 MiB per role), miss a chunk deadline or restart a role; prints every
# role's RSS, overruns and worst wake-up lateness. CI runs the same test for 120 s.
#
# Usage: tools/scripts/soak.sh [DURATION_S]
set -euo pipefail
cd "$(dirname "$0")/../.."
EATR_SOAK_S="${1:-3600}" cargo test --release -p eatr-tests --test multiprocess -- soak:: --nocapture 2>&1 \
    | grep -E '^soak|test result|panicked|assert'
