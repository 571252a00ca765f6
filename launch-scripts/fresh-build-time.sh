#!/usr/bin/env bash
# How long a new user waits: a fresh clone with an empty build cache, the README's main
# command until its first control step, then the README's test command (issue #16;
# docs/results.md, "Build time"). Every output line is stamped with the seconds since the start.
#
#   launch-scripts/fresh-build-time.sh [--rev REV] [--dir DIR]
#
# --rev  the commit to clone (default HEAD of this checkout)
# --dir  where the clone and its build cache go (default a new directory under /tmp; removed
#        first). Run nothing else meanwhile: the figures are the machine's.
#
# Prints the two times; the stamped logs are DIR/main.log and DIR/test.log.
set -euo pipefail
rev=HEAD
dir=""
while [ $# -gt 0 ]; do
  case "$1" in
    --rev) rev="$2"; shift 2 ;;
    --dir) dir="$2"; shift 2 ;;
    -h|--help) sed -n '2,12p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) echo "fresh-build-time.sh: unknown option $1 (try --help)" >&2; exit 2 ;;
  esac
done
root="$(cd "$(dirname "$0")/.." && pwd)"
commit="$(git -C "$root" rev-parse --verify "$rev^{commit}")"
dir="${dir:-$(mktemp -d /tmp/fresh-build.XXXXXX)}"
rm -rf "$dir/clone" "$dir/target"
mkdir -p "$dir"
git clone -q "$root" "$dir/clone"
git -C "$dir/clone" checkout -q "$commit"
cd "$dir/clone"
export CARGO_TARGET_DIR="$dir/target"
start=$(date +%s.%N)
elapsed() { awk -v s="$start" -v n="$(date +%s.%N)" 'BEGIN { printf "%.1f", n - s }'; }
stamp() { while IFS= read -r line; do printf '%7s %s\n' "$(elapsed)" "$line"; done; }
if ! launch-scripts/run.sh --duration 10 2>&1 | stamp > "$dir/main.log"; then
  echo "fresh-build-time.sh: the main command failed; see $dir/main.log" >&2
  tail -n 5 "$dir/main.log" >&2
  exit 1
fi
first=$(awk '$NF == "converged" { print $1; exit }' "$dir/main.log")
main_end=$(elapsed)
set +e
cargo test --workspace 2>&1 | stamp > "$dir/test.log"
tests=${PIPESTATUS[0]}
set -e
test_end=$(elapsed)
echo "commit $commit"
echo "first control step (converged) after ${first:-never} s; main command ended after $main_end s"
awk -v a="$main_end" -v b="$test_end" 'BEGIN { printf "test command after it: %.1f s\n", b - a }'
echo "test command exit status $tests; logs in $dir"
exit "$tests"
