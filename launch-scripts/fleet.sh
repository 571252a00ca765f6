#!/usr/bin/env bash
# A fleet of jets on several hosts, emulated with Linux network namespaces on this machine:
# the fleet's router (`appj router`) in one namespace, three "hosts" running the jets' plant
# and controller nodes as the router's clients, a second controller of jet-1 on another host as
# its hot standby, and the monitors in a fifth namespace. During the run the active controller
# of jet-1 is killed (SIGKILL) and later the router is stopped for 3 s and started again.
# A fleet view (`appj monitor --all`) runs beside them. Prints a report per jet and the verdict
# against the targets; exits non-zero on a miss.
#
#   launch-scripts/fleet.sh [--jets 8] [--minutes 5] [--period 0.1] [--secure] [--release]
#                           [--out DIR] [--no-latency-target]
#
# --jets     jets (default 8), spread over the three hosts
# --minutes  wall-clock minutes of the run (default 5)
# --period   wall-clock seconds per 0.5 s sample (default 0.1: five times faster than the jet)
# --secure   the secured router (configs/zenoh/fleet-router.json5): every node authenticates
#            with its role's user of configs/zenoh/users.txt, the router enforces the rules
# --release  the release binaries
# --out      directory for the logs, the recordings and report.md (default runs/fleet-<timestamp>)
# --no-latency-target
#            report the latency p99 without judging it; every other target still decides the
#            exit status. For CI, where a debug build of 8 jets shares two cores with other jobs
#            and the 10 ms is a benchmark's figure, not a test's.
#
# Needs root (ip netns, a bridge, veth pairs) with the right to create network namespaces (not
# an unprivileged container), ip (iproute2) and flock (util-linux), and says which is missing
# before it builds or creates anything. Under sudo it builds as the user who ran sudo, in a
# login shell of theirs (their cargo and build cache). Everything it creates is named af<pid>-*
# and is removed when it ends. Addresses: 10.77.0.1 the router, .11–.13 the hosts, .20 the
# monitors.
set -euo pipefail
jets=8
minutes=5
period=0.1
profile=debug
secure=0
out=""
latency_target=1
while [ $# -gt 0 ]; do
  case "$1" in
    --jets) jets="$2"; shift 2 ;;
    --minutes) minutes="$2"; shift 2 ;;
    --period) period="$2"; shift 2 ;;
    --release) profile=release; shift ;;
    --out) out="$2"; shift 2 ;;
    --secure) secure=1; shift ;;
    --no-latency-target) latency_target=0; shift ;;
    -h|--help) sed -n '2,30p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) echo "fleet.sh: unknown option $1 (try --help)" >&2; exit 2 ;;
  esac
done
# What the run needs, checked before anything is built or created.
if [ "$(id -u)" != 0 ]; then
  echo "fleet.sh: needs root, for ip netns (try sudo)" >&2
  exit 2
fi
for tool in ip flock; do
  command -v "$tool" >/dev/null 2>&1 || {
    echo "fleet.sh: needs $tool on the PATH (ip: iproute2, flock: util-linux)" >&2
    exit 2
  }
done
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"
# Under sudo, the build (and the run's directory) is the user's who ran sudo, in a login shell
# of theirs: sudo's PATH has no rustup cargo (~/.cargo/bin), and a build as root would leave
# root-owned files in the user's build cache and runs/.
as_user() {
  if [ -n "${SUDO_USER:-}" ] && [ "$SUDO_USER" != root ]; then
    runuser -u "$SUDO_USER" -- bash -lc 'cd "$1" && shift && exec "$@"' fleet.sh "$root" "$@"
  else
    "$@"
  fi
}
builder="${SUDO_USER:-root}"
[ "$builder" = root ] || command -v runuser >/dev/null 2>&1 || {
  echo "fleet.sh: needs runuser (util-linux) to build as $builder, who ran sudo" >&2
  exit 2
}
as_user cargo --version >/dev/null 2>&1 || {
  if [ "$builder" = root ]; then
    echo "fleet.sh: no cargo on root's PATH: install a Rust toolchain for root, or run" \
      "fleet.sh with sudo from the account that has one" >&2
  else
    echo "fleet.sh: no cargo in a login shell of $builder, who ran sudo (bash -lc cargo):" \
      "put the toolchain on that user's PATH in ~/.profile (rustup's installer does)" >&2
  fi
  exit 2
}
probe="af$$-probe"
if ! err=$(ip netns add "$probe" 2>&1); then
  echo "fleet.sh: cannot create a network namespace ($err): needs root with CAP_SYS_ADMIN and" \
    "CAP_NET_ADMIN, as on a host or a virtual machine, not in an unprivileged container" >&2
  exit 2
fi
ip netns del "$probe"
# The addresses are fixed: one run at a time.
exec 9>/tmp/appj-fleet.lock
flock -n 9 || { echo "fleet.sh: another fleet run is going on (/tmp/appj-fleet.lock)" >&2; exit 2; }

out="${out:-runs/fleet-$(date -u +%Y%m%dT%H%M%SZ)}"
as_user mkdir -p "$out"

echo "fleet.sh: building as $builder..." >&2
if [ "$profile" = release ]; then
  as_user cargo build --workspace --bins --quiet --release
else
  as_user cargo build --workspace --bins --quiet
fi
target_dir="$(as_user cargo metadata --format-version 1 --no-deps | sed -n 's/.*"target_directory":"\([^"]*\)".*/\1/p')"
bin="$target_dir/$profile"

# Names of this run's own (with the script's process id), so that two runs never tear down
# each other's namespaces.
tag="af$$"
router_ns=$tag-router
hosts=("$tag-h1" "$tag-h2" "$tag-h3")
monitor_ns=$tag-mon
bridge=$tag-br
router_ep=tcp/10.77.0.1:7447
router_config=configs/zenoh/router.json5
# The client arguments of a node of role $1 (plant, controller, monitor).
client() {
  if [ "$secure" = 1 ]; then
    echo --zenoh-config configs/zenoh/secure-client.json5 --connect "$router_ep" \
      --zenoh-user "$1" --zenoh-password-file configs/zenoh/users.txt
  else
    echo --zenoh-config configs/zenoh/client.json5 --connect "$router_ep"
  fi
}
if [ "$secure" = 1 ]; then router_config=configs/zenoh/fleet-router.json5; fi
pids=()

teardown() {
  for pid in "${pids[@]}"; do kill -INT "$pid" 2>/dev/null || true; done
  sleep 1
  for pid in "${pids[@]}"; do kill -KILL "$pid" 2>/dev/null || true; done
  for ns in "$router_ns" "${hosts[@]}" "$monitor_ns"; do ip netns del "$ns" 2>/dev/null || true; done
  ip link del "$bridge" 2>/dev/null || true
}
trap teardown EXIT

ip link add "$bridge" type bridge
ip link set "$bridge" up
n=0
add_host() {
  local ns="$1" addr="$2"
  n=$((n + 1))
  ip netns add "$ns"
  ip link add "$tag-v$n" type veth peer name eth0 netns "$ns"
  ip link set "$tag-v$n" master "$bridge" up
  ip netns exec "$ns" ip addr add "$addr/24" dev eth0
  ip netns exec "$ns" ip link set eth0 up
  ip netns exec "$ns" ip link set lo up
}
add_host "$router_ns" 10.77.0.1
add_host "${hosts[0]}" 10.77.0.11
add_host "${hosts[1]}" 10.77.0.12
add_host "${hosts[2]}" 10.77.0.13
add_host "$monitor_ns" 10.77.0.20

start_router() {
  ip netns exec "$router_ns" "$bin/appj" router --config "$router_config" --listen "$router_ep" \
    2>>"$out/router.log" &
  router_pid=$!
  pids+=("$router_pid")
}
start_router
sleep 1

# The fleet view (`appj monitor --all`), a table every 5 s.
ip netns exec "$monitor_ns" "$bin/appj" monitor --all --refresh 5 $(client monitor) \
  >"$out/fleet-view.txt" 2>"$out/fleet-view.log" &
pids+=($!)

samples=$(awk -v m="$minutes" -v p="$period" 'BEGIN { printf "%d", m * 60 / p }')
plant_pids=()
for k in $(seq 1 "$jets"); do
  jet="jet-$k"
  host="${hosts[$(( (k - 1) % 3 ))]}"
  ip netns exec "$monitor_ns" "$bin/appj" monitor --jet "$jet" --record "$out/$jet.csv" $(client monitor) \
    >/dev/null 2>"$out/monitor-$jet.log" &
  pids+=($!)
  ip netns exec "$host" "$bin/plant-node" run --jet "$jet" --period "$period" --samples "$samples" \
    --watchdog 1 --wait-for-controller 120 $(client plant) 2>"$out/plant-$jet.log" &
  plant_pids+=($!)
  pids+=($!)
  ip netns exec "$host" "$bin/controller-node" run --jet "$jet" --period "$period" \
    --config configs/control.toml $(client controller) 2>"$out/controller-$jet.log" &
  pids+=($!)
  if [ "$k" = 1 ]; then
    active_pid=$!
    sleep 1
    # The standby of jet-1, on the next host.
    ip netns exec "${hosts[1]}" "$bin/controller-node" run --jet "$jet" --period "$period" \
      --config configs/control.toml $(client controller) 2>"$out/standby-$jet.log" &
    pids+=($!)
  fi
done
run_s=$(awk -v m="$minutes" 'BEGIN { printf "%d", m * 60 }')
echo "fleet.sh: $jets jets on ${#hosts[@]} hosts through the router at $router_ep for $minutes min; logs in $out" >&2

sleep $(( run_s / 3 ))
echo "fleet.sh: killing jet-1's active controller (pid $active_pid)" >&2
kill -KILL "$active_pid"
sleep $(( run_s / 3 ))
echo "fleet.sh: stopping the router for 3 s" >&2
kill -INT "$router_pid"
wait "$router_pid" || true
sleep 3
start_router
echo "fleet.sh: router back" >&2

status=0
for pid in "${plant_pids[@]}"; do wait "$pid" || status=1; done
sleep 2
for pid in "${pids[@]}"; do kill -INT "$pid" 2>/dev/null || true; done
sleep 2

# The report: per jet, from its recording (rows, statuses, latency, deadline misses; the
# router's outage is the largest gap in the recorded sequence numbers) and its plant's log.
t_ini=5
report="$out/report.md"
{
  echo "| jet | rows | converged | latency p99 ms | deadline misses | watchdog trips | samples to solved after the router's return |"
  echo "|---|---|---|---|---|---|---|"
} >"$report"
miss=0
for k in $(seq 1 "$jets"); do
  jet="jet-$k"
  csv="$out/$jet.csv"
  summary=$("$bin/appj" summary "$csv" 2>/dev/null || echo '{}')
  p99=$(echo "$summary" | sed -n 's/.*"latency_p99_ms": \([0-9.]*\).*/\1/p')
  converged=$(echo "$summary" | sed -n 's/.*"converged": \([0-9]*\).*/\1/p')
  rows=$(echo "$summary" | sed -n 's/.*"rows": \([0-9]*\).*/\1/p')
  # Columns: seq (2), deadline_misses (15), status (16).
  misses=$(awk -F, 'NR > 1 && $15 + 0 > m { m = $15 + 0 } END { print m + 0 }' "$csv")
  back=$(awk -F, 'NR > 1 {
      if (prev != "" && $2 - prev > gap) { gap = $2 - prev; start = $2; solved = "" }
      if (start != "" && solved == "" && ($16 == "converged" || $16 == "max_iterations")) solved = $2
      prev = $2 }
    END { if (start == "" || solved == "") print "none"; else print solved - start }' "$csv")
  trips=$(sed -n 's/.*watchdog_trips: \([0-9]*\).*/\1/p' "$out/plant-$jet.log" | tail -n 1)
  echo "| $jet | ${rows:-0} | ${converged:-0} | ${p99:-} | $misses | ${trips:-?} | $back |" >>"$report"
  if [ -z "$p99" ] || { [ "$latency_target" = 1 ] && awk -v p="$p99" 'BEGIN { exit !(p >= 10) }'; } ||
     [ "$misses" != 0 ] ||
     [ "${trips:-}" != 1 ] || [ "$back" = none ] || [ "$back" -gt $(( t_ini + 2 )) ]; then
    miss=1
  fi
done
took_over=no
grep -q 'active controller of the jet' "$out/standby-jet-1.log" && took_over=yes
[ "$took_over" = yes ] || miss=1
{
  echo
  echo "jet-1's standby took over after the kill: $took_over"
  if [ "$latency_target" = 1 ]; then latency="latency p99 < 10 ms and "; else latency="latency reported, not judged; "; fi
  echo "targets: ${latency}0 deadline misses on every jet; one watchdog trip per plant (the router's 3 s outage, none at the kill); back in charge within T_ini + 2 = $(( t_ini + 2 )) samples of the router's return"
} >>"$report"
{
  echo
  echo "The fleet view (\`appj monitor --all\`) at the end of the run:"
  echo
  echo '```'
  awk 'BEGIN { RS = ""; } { last = $0 } END { print last }' "$out/fleet-view.txt"
  echo '```'
} >>"$report"
cat "$report"
if [ "$status" != 0 ] || [ "$miss" != 0 ]; then
  echo "fleet.sh: a target was missed (or a plant failed); logs in $out" >&2
  exit 1
fi
echo "fleet.sh: every target met; logs in $out" >&2
