#!/usr/bin/env bash
# Checks that the README's test command can reuse the main command's build: every package that
# both builds compile gets the same features in both (issue #16; docs/results.md, "Build time").
# Cargo hashes a crate's features into its artifact, so one differing crate (say regex-syntax,
# whose Unicode tables proptest turns on) is compiled twice, and so is everything above it:
# tracing-subscriber, every Zenoh crate, appj and the binaries.
#
#   launch-scripts/check-features.sh
#
# Compares `cargo tree --workspace -e features` of the main build (`-e no-dev`, as
# `launch-scripts/run.sh` builds) with that of the test build (with the dev-dependencies). Exits
# 1 and names each package whose features differ; the cure is to name that package among
# appj's dependencies with the test build's features (as Cargo.toml does for getrandom and
# regex-syntax). Reads the lock file only; builds nothing.
set -euo pipefail
cd "$(dirname "$0")/.."

features() {
  # One line per package and build (host or target): "name version features".
  cargo tree --workspace --locked -f '{p} {f}' --prefix none "$@" |
    sed 's/ (\*)$//; s/ (proc-macro)//; s/ (\/[^)]*)//' | sort -u
}
main=$(features -e no-dev)
test=$(features)

# A package of the main build whose feature line does not appear in the test build, although
# the test build compiles that package (at that version) too.
differ=$(comm -23 <(echo "$main") <(echo "$test") | while read -r name version _; do
  if echo "$test" | grep -q "^$name $version"; then
    echo "  $name $version: main build [$(echo "$main" | grep "^$name $version" | cut -d' ' -f3- | paste -sd'|')]," \
      "test build [$(echo "$test" | grep "^$name $version" | cut -d' ' -f3- | paste -sd'|')]"
  fi
done)
if [ -n "$differ" ]; then
  echo "check-features.sh: the test build would compile these packages again, with other features:" >&2
  echo "$differ" >&2
  exit 1
fi
echo "check-features.sh: every package of the main build has the same features in the test build"
