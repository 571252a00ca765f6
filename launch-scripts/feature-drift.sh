#!/usr/bin/env bash
# Lists the crates that the nodes' build (launch-scripts/run.sh: plant-node, controller-node
# and appj without the `train` feature) and the test build (`cargo test --workspace`) would
# compile with different features: each such crate, and everything above it, would be
# compiled twice, so that the first `cargo test` after `run.sh` rebuilt much of the world.
# Exits 1 when there is one; the fix is a line in the feature-unification block of
# Cargo.toml. (.ci/run runs it.)
set -euo pipefail
cd "$(dirname "$0")/.."
# One line "name@version feature" per feature of each package, and "name@version -" for the
# package itself, over every place it occurs in the graph.
pairs() {
  cargo tree "$@" -f '{p} {f}' --prefix none --no-dedupe | sed 's/ (.*)//' |
    awk 'NF { key = $1 "@" $2; print key " -"; n = split($3, f, ",");
              for (i = 1; i <= n; i++) print key " " f[i] }' | sort -u
}
nodes=$(mktemp) tests=$(mktemp) both=$(mktemp)
trap 'rm -f "$nodes" "$tests" "$both"' EXIT
pairs -p plant-node -p controller-node -p appj --no-default-features -e normal,build > "$nodes"
pairs --workspace -e normal,build,dev > "$tests"
# Packages in both builds (appj itself differs by `train`, as intended).
comm -12 <(cut -d' ' -f1 "$nodes" | sort -u) <(cut -d' ' -f1 "$tests" | sort -u) |
  grep -v '^appj@' > "$both" || true
drift=$(comm -3 <(grep -F -f "$both" "$nodes") <(grep -F -f "$both" "$tests") | sed 's/^\t/tests: /; t; s/^/nodes: /')
if [ -n "$drift" ]; then
  echo "feature-drift.sh: crates compiled with other features by the tests than by run.sh:" >&2
  echo "$drift" >&2
  exit 1
fi
echo "feature-drift.sh: run.sh's build and the tests' agree on the features of $(wc -l < "$both") crates"
