#!/bin/sh
# A stand-in for a lab program behind `plant-node bridge`: a first-order "jet" in POSIX sh.
#
#   plant-node bridge -- sh launch-scripts/examples/toy-plant.sh [SAMPLES] [PERIOD_S]
#
# It prints one measurement line per sample on stdout and, after each one, reads one input
# line from stdin (the bridge's answer; see msgs/README.md for both formats). Ts relaxes
# toward 25 + 2 P °C and Tg toward Ts + 20 °C; the distance is 4 mm. After SAMPLES samples
# (default 40) it exits. Sample 3 is deliberately not a measurement, to show that the bridge
# drops it and the controller sees the gap. PERIOD_S (default 0) sleeps between samples, as
# real hardware would.
samples="${1:-40}"
period="${2:-0}"
p=3
ts=31
tg=51
k=0
while [ "$k" -lt "$samples" ]; do
  if [ "$k" -eq 3 ]; then
    echo "sensor glitch: not a measurement"
    k=$((k + 1))
    continue
  fi
  echo "{\"ts_c\": $ts, \"tg_c\": $tg, \"distance_mm\": 4.0}"
  IFS= read -r line || exit 0
  # The power from `"power_w":3.5`; lines without one (there are none today) keep it.
  q=$(printf '%s\n' "$line" | sed -n 's/.*"power_w":\([-+0-9.eE]*\).*/\1/p')
  [ -n "$q" ] && p="$q"
  [ "$period" != 0 ] && sleep "$period"
  set -- $(awk -v p="$p" -v ts="$ts" -v tg="$tg" 'BEGIN {
    ts += 0.5 * (25 + 2 * p - ts); tg += 0.5 * (ts + 20 - tg); printf "%.4f %.4f\n", ts, tg }')
  ts=$1
  tg=$2
  k=$((k + 1))
done
