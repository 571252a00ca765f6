#!/usr/bin/env bash
# A soak of the loop of separate processes: the main command (plant node, controller node,
# monitor) run accelerated for many steps, the resident memory of each process sampled every
# 5 s, the machine's own stops watched beside them (`appj stall-watch`), and a report of
# memory, latency per tenth of the run, statuses, fallbacks and deadline misses with the
# verdict against the targets, the steps that went wrong and the machine's stops
# (`appj soak-report`).
#
#   launch-scripts/soak.sh [--steps N] [--period S] [--release] [--controller-nice N]
#                          [--config FILE] [--out DIR]
#
# --steps    control steps (default 20000)
# --period   wall-clock seconds per 0.5 s sample (default 0.02: 20000 steps in under 7 minutes)
# --release  the release binaries (the targets are for them)
# --controller-nice  the controller node's nice value (run.sh; negative needs root)
# --config   the controller node's configuration (run.sh; default configs/control.toml)
# --out      directory for logs, the recording, rss.csv, stalls.csv and report.md (default
#            runs/soak-<timestamp>)
#
# Exits with the report's verdict: non-zero when a target is missed.
set -euo pipefail
steps=20000
period=0.02
release=()
nice_args=()
config_args=()
out=""
while [ $# -gt 0 ]; do
  case "$1" in
    --steps) steps="$2"; shift 2 ;;
    --period) period="$2"; shift 2 ;;
    --release) release=(--release); shift ;;
    --controller-nice) nice_args=(--controller-nice "$2"); shift 2 ;;
    --config) config_args=(--config "$2"); shift 2 ;;
    --out) out="$2"; shift 2 ;;
    -h|--help) sed -n '2,17p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) echo "soak.sh: unknown option $1 (try --help)" >&2; exit 2 ;;
  esac
done
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"
out="${out:-runs/soak-$(date -u +%Y%m%dT%H%M%SZ)}"
mkdir -p "$out"
duration=$(awk -v n="$steps" 'BEGIN { printf "%g", (n - 1) * 0.5 }')
# The reference steps every 30 s of model time through 37, 39.5, 38 and 40.5 °C, and the
# distance moves at random in 2–7 mm, so that the controller keeps working (a step of the
# reference is where the SQP iterates most).
reference=$(awk -v d="$duration" 'BEGIN { split("37 39.5 38 40.5", r, " ");
  for (t = 0; t <= d; t += 30) printf "%s%d:%s", (t ? "," : ""), t, r[(t / 30) % 4 + 1] }')
# The monitor's table is not needed for hours: keep it off the terminal.
# An endpoint of its own, so that nothing else on this machine joins its network.
port=$(( 20000 + RANDOM % 20000 ))
launch-scripts/run.sh --period "$period" --duration "$duration" "${release[@]}" "${nice_args[@]}" "${config_args[@]}" --endpoint "tcp/127.0.0.1:$port" \
  --reference "$reference" --distance random:1 --memory "$out/rss.csv" --stalls "$out/stalls.csv" \
  --out "$out" > /dev/null
profile=debug
[ ${#release[@]} -gt 0 ] && profile=release
target_dir="$(cargo metadata --format-version 1 --no-deps | sed -n 's/.*"target_directory":"\([^"]*\)".*/\1/p')"
"$target_dir/$profile/appj" soak-report --rss "$out/rss.csv" --recording "$out/recording.csv" \
  --stalls "$out/stalls.csv" \
  | tee "$out/report.md"
