#!/usr/bin/env bash
# The flake hunt (issue 14): the full suite, `make test` exactly as CI runs it, N times in a row on a fresh
# clone of this checkout's HEAD, with a CPU hog (one busy Python loop at the tests' priority) running the
# whole time. Bounded: the hog stops itself after 4 hours and is killed at the end. Not part of CI.
#
#   bench/flakehunt.sh [N]        # default 10; ~9-10 min per run on a 2-core machine under the hog
#
# Prints one line per run (exit code, seconds, pytest's summary) and keeps each run's log in the work dir.
set -u
N=${1:-10}
SRC=$(cd "$(dirname "$0")/.." && pwd)
WORK=$(mktemp -d -t attctl-flakehunt-XXXXXX)
git clone -q "$SRC" "$WORK/repo"
cd "$WORK/repo" || exit 1
python3 -c "import time
end = time.monotonic() + 4 * 3600
while time.monotonic() < end: pass" &
HOG=$!
trap 'kill $HOG 2>/dev/null' EXIT
echo "flake hunt: $N runs of make test at $(git log --oneline -1), CPU hog pid $HOG, logs in $WORK"
make setup > "$WORK/setup.log" 2>&1 || { echo "make setup failed: $WORK/setup.log"; exit 1; }
failed=0
for i in $(seq 1 "$N"); do
  s=$(date +%s)
  make test > "$WORK/run$i.log" 2>&1
  rc=$?
  [ $rc -eq 0 ] || failed=$((failed + 1))
  echo "run $i rc=$rc $(( $(date +%s) - s )) s $(grep -E '[0-9]+ (passed|failed)' "$WORK/run$i.log" | tail -1)"
done
echo "flake hunt: $((N - failed)) of $N runs green"
[ $failed -eq 0 ]
