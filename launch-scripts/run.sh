#!/usr/bin/env bash
# Start the APPJ loop as separate processes on loopback: the plant node, the controller node
# (NPV-DeePC on the shipped HyperDNN by default) and a monitor that prints and records what
# crosses the topics.
#
#   launch-scripts/run.sh [--period S] [--duration S] [--distance PROFILE] [--noise STD]
#                         [--controller npv|neural|deepc|mpc] [--reference REF]
#                         [--jet ID] [--endpoint EP] [--secure] [--release] [--memory FILE]
#                         [--stalls FILE]
#                         [--controller-nice N] [--dashboard] [--dashboard-listen ADDR]
#                         [--standby] [--config FILE] [--out DIR]
#
# --period    wall-clock seconds per 0.5 s sample (default 0.5; 0.05 plays 10x faster)
# --duration  model seconds to run (default 120); 0 runs until Ctrl-C
# --distance  constant mm, steps `t:d,...`, or a scenario name (default: tracking)
# --noise     measurement noise σ on Ts and Tg in °C (default 0)
# --controller  which controller (default npv)
# --reference Ts reference: tracking, a constant °C, or steps `t:°C,...` (default tracking)
# --jet       jet id (default jet0)
# --endpoint  where the plant node listens and the others connect (default tcp/127.0.0.1:7447)
# --secure    run the secured loop: the plant node is a router enforcing the access-control
#             rules of configs/zenoh/secure-router.json5, the others authenticate as its clients
# --release   build and run the release binaries (optimised; the first build takes longer)
# --memory    sample each process's resident memory every 5 s into FILE (CSV, Linux /proc)
# --stalls    record the stops of the whole machine of 10 ms or more into FILE (`appj
#             stall-watch`: CSV of seconds since the start and the gap in ms)
# --controller-nice  run the controller node at this nice value (default 0; a negative value,
#             a higher priority as a control computer would give it, needs root)
# --dashboard also serve the live web page (`appj dashboard`) and print its address; under
#             --secure it authenticates as `operator`, who may change the reference
# --dashboard-listen  the page's address (default 127.0.0.1:8080; port 0 picks a free one)
# --standby   also start a second controller node for the jet, a hot standby that takes over
#             when the first one dies (try `kill -9 $(cat DIR/controller.pid)`)
# --config    the controller nodes' configuration (default configs/control.toml; for example a
#             copy with `[sqp] real_time_iteration = true`)
# --out       directory for logs and the recording (default runs/<timestamp>)
#
# The output directory gets plant.log, controller.log, monitor.log, the monitor's table
# (monitor.txt), its CSV recording (recording.csv) and a figure of it (recording.svg); with
# --dashboard also dashboard.log and the page's recordings (dashboard/); with --standby
# standby.log; with --stalls stall-watch.log (the watcher's errors); the controllers' process
# ids in controller.pid (and standby.pid).
# Ctrl-C stops every process cleanly; logs and the recording stay in the output directory.
set -euo pipefail

period=0.5
duration=120
distance=tracking
noise=0
jet=jet0
out=""
controller=npv
reference=tracking
secure=0
profile=debug
memory=""
stalls=""
controller_nice=0
endpoint=tcp/127.0.0.1:7447
dashboard=0
dashboard_listen=127.0.0.1:8080
standby=0
control_config=configs/control.toml
while [ $# -gt 0 ]; do
  case "$1" in
    --period) period="$2"; shift 2 ;;
    --duration) duration="$2"; shift 2 ;;
    --distance) distance="$2"; shift 2 ;;
    --noise) noise="$2"; shift 2 ;;
    --jet) jet="$2"; shift 2 ;;
    --controller) controller="$2"; shift 2 ;;
    --reference) reference="$2"; shift 2 ;;
    --out) out="$2"; shift 2 ;;
    --secure) secure=1; shift ;;
    --release) profile=release; shift ;;
    --memory) memory="$2"; shift 2 ;;
    --stalls) stalls="$2"; shift 2 ;;
    --controller-nice) controller_nice="$2"; shift 2 ;;
    --endpoint) endpoint="$2"; shift 2 ;;
    --dashboard) dashboard=1; shift ;;
    --dashboard-listen) dashboard=1; dashboard_listen="$2"; shift 2 ;;
    --standby) standby=1; shift ;;
    --config) control_config="$2"; shift 2 ;;
    -h|--help) sed -n '2,39p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) echo "run.sh: unknown option $1 (try --help)" >&2; exit 2 ;;
  esac
done

root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"
out="${out:-runs/$(date -u +%Y%m%dT%H%M%SZ)}"
mkdir -p "$out"

echo "run.sh: building (the first build takes several minutes)..." >&2
# With appj's default features (the training stack too): `cargo test` then reuses this build
# (docs/results.md, "Build time").
packages=(--workspace)
if [ "$profile" = release ]; then
  cargo build "${packages[@]}" --bins --quiet --release
else
  cargo build "${packages[@]}" --bins --quiet
fi
target_dir="$(cargo metadata --format-version 1 --no-deps | sed -n 's/.*"target_directory":"\([^"]*\)".*/\1/p')"
bin="$target_dir/$profile"

samples_args=()
count_args=()
if [ "$duration" != "0" ]; then
  samples=$(awk -v d="$duration" 'BEGIN { printf "%d", d / 0.5 + 1 }')
  samples_args=(--samples "$samples")
  count_args=(--count "$samples")
fi

plant_net=(--listen "$endpoint")
client_net=(--connect "$endpoint")
controller_net=(--connect "$endpoint")
dashboard_net=(--connect "$endpoint")
if [ "$secure" = 1 ]; then
  dashboard_net+=(--zenoh-config configs/zenoh/secure-client.json5
    --zenoh-user operator --zenoh-password-file configs/zenoh/users.txt)
  plant_net+=(--zenoh-config configs/zenoh/secure-router.json5)
  client_net+=(--zenoh-config configs/zenoh/secure-client.json5
    --zenoh-user monitor --zenoh-password-file configs/zenoh/users.txt)
  controller_net+=(--zenoh-config configs/zenoh/secure-client.json5
    --zenoh-user controller --zenoh-password-file configs/zenoh/users.txt)
fi

pids=()
# The stall watcher's id, not in pids: the memory sampler reads the monitor's id from its place
# there. It is stopped with TERM: a background job of a script ignores INT.
stall_pid=""
stop() {
  trap - INT TERM
  for pid in "${pids[@]}"; do kill -INT "$pid" 2>/dev/null || true; done
  if [ -n "$stall_pid" ]; then kill -TERM "$stall_pid" 2>/dev/null || true; fi
  wait || true
}
draw() {
  "$bin/appj" plot "$out/recording.csv" --out "$out/recording.svg" 2>>"$out/monitor.log" ||
    echo "run.sh: could not draw the recording; see $out/monitor.log" >&2
}
trap 'stop; draw; echo "run.sh: stopped; logs and recording in $out" >&2; exit 130' INT TERM

# The machine's own stops, watched from before the first process starts.
if [ -n "$stalls" ]; then
  "$bin/appj" stall-watch --out "$stalls" 2>"$out/stall-watch.log" &
  stall_pid=$!
fi

# The plant listens first and holds its first measurement until the controller is alive; the
# monitor connects before the controller, so the recording starts at sequence number 0 and
# the controller acts from the first sample.
"$bin/plant-node" run --jet "$jet" --period "$period" --distance "$distance" \
  --noise-std "$noise" --wait-for-controller 60 "${samples_args[@]}" "${plant_net[@]}" \
  2>"$out/plant.log" &
plant_pid=$!
pids+=($plant_pid)
"$bin/appj" monitor --jet "$jet" "${count_args[@]}" --record "$out/recording.csv" \
  "${client_net[@]}" 2>"$out/monitor.log" > >(tee "$out/monitor.txt") &
pids+=($!)
if [ "$dashboard" = 1 ]; then
  "$bin/appj" dashboard --jet "$jet" --listen "$dashboard_listen" --record-dir "$out/dashboard" \
    "${dashboard_net[@]}" 2>"$out/dashboard.log" &
  pids+=($!)
  # Its address, as it printed it (a port 0 becomes the one it got).
  for _ in $(seq 50); do
    address=$(sed -n 's/^dashboard of .* at \(http:[^ ]*\)$/\1/p' "$out/dashboard.log")
    [ -n "$address" ] && break
    sleep 0.1
  done
  if [ -z "$address" ]; then
    echo "run.sh: the dashboard did not start; see $out/dashboard.log" >&2
    tail -n 5 "$out/dashboard.log" >&2
    stop
    exit 1
  fi
  echo "run.sh: dashboard at $address" >&2
fi
# Let the monitor connect before the controller (whose liveliness starts the plant).
sleep 1
# A controller node for the jet, logging to $1.
start_controller() {
  nice -n "$controller_nice" \
    "$bin/controller-node" run --jet "$jet" --controller "$controller" --reference "$reference" \
    --period "$period" --config "$control_config" "${controller_net[@]}" \
    2>"$1" &
}
start_controller "$out/controller.log"
controller_pid=$!
pids+=($controller_pid)
echo "$controller_pid" > "$out/controller.pid"
controllers=("$controller_pid")
if [ "$standby" = 1 ]; then
  # Younger, so it stands by (the oldest controller ticket drives the jet).
  sleep 1
  start_controller "$out/standby.log"
  standby_pid=$!
  pids+=($standby_pid)
  echo "$standby_pid" > "$out/standby.pid"
  controllers+=("$standby_pid")
  echo "run.sh: controller $controller_pid drives the jet, $standby_pid stands by" >&2
fi

# Resident memory of the three processes, every 5 s, until the plant finishes.
rss_kib() { sed -n 's/^VmRSS:[[:space:]]*\([0-9]*\) kB/\1/p' "/proc/$1/status" 2>/dev/null || echo 0; }
if [ -n "$memory" ]; then
  echo "t_s,plant_kib,controller_kib,monitor_kib" > "$memory"
  (
    start=$(date +%s)
    while kill -0 "$plant_pid" 2>/dev/null; do
      echo "$(( $(date +%s) - start )),$(rss_kib "$plant_pid"),$(rss_kib "$controller_pid"),$(rss_kib "${pids[1]}")" >> "$memory"
      sleep 5
    done
  ) &
fi

status=0
wait "$plant_pid" || status=$?
alive=0
for pid in "${controllers[@]}"; do
  if kill -0 "$pid" 2>/dev/null; then alive=1; fi
done
if [ "$alive" = 0 ]; then
  echo "run.sh: the controller node exited early; see $out/controller.log" >&2
  tail -n 20 "$out/controller.log" >&2
  status=1
fi
# Give the monitor a moment to print the last measurement, then stop it.
sleep 1
stop
if [ "$status" -ne 0 ]; then
  echo "run.sh: plant node failed (exit $status); see $out/plant.log" >&2
  tail -n 20 "$out/plant.log" >&2
  exit "$status"
fi
draw
echo "run.sh: done; logs and recording in $out" >&2
