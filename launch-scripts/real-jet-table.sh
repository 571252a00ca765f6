#!/usr/bin/env bash
# The whole path on jets like the real one, against the oracle (issue #30, items 3 and 6;
# docs/real-jet.md, "The calibrated jets from identified samples"): for each plant, identify
# it through its topics (a plant node and `appj identify`, 2,000 samples unless told), train a
# HyperDNN and a plain DNN of each network size on the recording, then `appj oracle --noise`
# with every controller (NPV-DeePC and Neural DeePC on the new models, DeePC and MPC built from
# the same recording).
#
#   launch-scripts/real-jet-table.sh [--samples N] [--plants LIST] [--networks LIST] [--out DIR]
#                                    [--config FILE] [--debug]
#
# --samples  samples to identify per plant (default 2000: about 17 minutes of jet time, played
#            at 0.02 s a sample; at least 600, DeePC's 300 from the training part)
# --plants   comma-separated names among: mesbah-2019-glass, mesbah-2020, mesbah-2022,
#            older-rig, thick-glass (default all)
# --networks comma-separated network sizes of `appj train --config` trained from scratch, or
#            `refit`: the shipped models' output layers refitted (`--init-from --refit`, the
#            README's procedure for a jet that measures Ts and Tg; the shipped models read Tg,
#            so a Ts-only jet skips it); NAME-skip (c1-skip, refit-skip) adds the output
#            layer's linear path (`appj train --linear-skip`) (default c1,c3,refit)
# --out      directory for each plant's recording, models, logs and table (default
#            runs/real-jet-table-<timestamp>); the tables together in DIR/table.md (a second
#            run into the same DIR keeps its recordings and appends its tables)
# --config   the controllers' configuration (default configs/control.toml), such as
#            configs/control-lab-jet.toml; its name tags the tables (table-NETWORK-NAME.md)
# --debug    the dev build instead of the release binaries (CI's shortened run: no release
#            build of its own)
#
# The calibrated jets (configs/plants/calibrated/) measure Ts only, were fitted at 4 mm and are
# identified and tracked there, each with a reference inside its own reachable range; the
# paper's variants (Ts and Tg) are identified over a random distance and tracked on the
# scenario's profile. Release binaries; about 30 minutes for all of it on two cores (23 for
# c1 and c3, 6 for the two refits, 2026-12-18).
set -euo pipefail
samples=2000
plants="mesbah-2019-glass,mesbah-2020,mesbah-2022,older-rig,thick-glass"
networks="c1,c3,refit"
out=""
config=""
profile=release
while [ $# -gt 0 ]; do
  case "$1" in
    --samples) samples="$2"; shift 2 ;;
    --plants) plants="$2"; shift 2 ;;
    --networks) networks="$2"; shift 2 ;;
    --out) out="$2"; shift 2 ;;
    --config) config="$(realpath -m "$2")"; shift 2 ;;
    --debug) profile=debug; shift ;;
    -h|--help) sed -n '2,33p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) echo "real-jet-table.sh: unknown option $1 (try --help)" >&2; exit 2 ;;
  esac
done
config_args=()
tag=""
if [ -n "$config" ]; then
  [ -f "$config" ] || { echo "real-jet-table.sh: no configuration $config" >&2; exit 2; }
  config_args=(--config "$config")
  tag="-$(basename "$config" .toml)"
fi

root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"
out="${out:-runs/real-jet-table-$(date -u +%Y%m%dT%H%M%SZ)}"
mkdir -p "$out"
echo "real-jet-table.sh: building the $profile binaries..." >&2
if [ "$profile" = release ]; then
  cargo build --workspace --bins --quiet --release
else
  cargo build --workspace --bins --quiet
fi
target_dir="$(cargo metadata --format-version 1 --no-deps | sed -n 's/.*"target_directory":"\([^"]*\)".*/\1/p')"
bin="$target_dir/$profile"
# Runs a step with its output in LOG; on failure says which and where to look.
step() {
  local what="$1" log="$2"
  shift 2
  if ! "$@" > "$log" 2>&1; then
    echo "real-jet-table.sh: $what failed; the last lines of $log:" >&2
    tail -n 5 "$log" >&2
    exit 1
  fi
}

# name → plant file. The calibrated jets' files hold the reference and the distance their
# experiments track (`tracking_reference`, `tracking_distance`: src/scenario.rs).
plant_file() {
  case "$1" in
    mesbah-*) echo "configs/plants/calibrated/$1.toml" ;;
    older-rig|thick-glass) echo "configs/plants/$1.toml" ;;
    *) echo "real-jet-table.sh: unknown plant $1 (see --help)" >&2; exit 2 ;;
  esac
}

port=$(( 20000 + RANDOM % 20000 ))
IFS=',' read -r -a names <<< "$plants"
for name in "${names[@]}"; do
  file="$(plant_file "$name")"
  dir="$out/$name"
  mkdir -p "$dir"
  if [ -s "$dir/identified.jsonl" ] && grep -q '^recorded' "$dir/identify.log" 2>/dev/null; then
    # A recording of an earlier run into the same --out (another --networks): kept.
    identified=1
  else
    identified=0
  fi
  case "$name" in
    mesbah-*) identify_distance=4 ;;
    *) identify_distance=random:1 ;;
  esac
  reference="$(sed -n 's/^tracking_reference = "\(.*\)"/\1/p' "$file")"
  port=$(( port + 1 ))
  if [ "$identified" = 0 ]; then
    echo "real-jet-table.sh: $name: identifying $samples samples..." >&2
    "$bin/plant-node" run --plant "$file" --period 0.02 --distance "$identify_distance" \
      --listen "tcp/127.0.0.1:$port" > "$dir/plant.log" 2>&1 &
    plant_pid=$!
    if ! "$bin/appj" identify --connect "tcp/127.0.0.1:$port" --jet-file "$file" \
        --supervisor-plant "$file" --samples "$samples" --out "$dir/identified.jsonl" \
        > "$dir/identify.md" 2> "$dir/identify.log"; then
      kill "$plant_pid" 2> /dev/null || true
      echo "real-jet-table.sh: $name: identification failed; see $dir/identify.log" >&2
      exit 1
    fi
    kill "$plant_pid" 2> /dev/null || true
    wait "$plant_pid" 2> /dev/null || true
  fi
  IFS=',' read -r -a sizes <<< "$networks"
  for size in "${sizes[@]}"; do
    echo "real-jet-table.sh: $name: training $size..." >&2
    # NAME-skip: NAME with the output layer's linear path beside the network (--linear-skip).
    kind="${size%-skip}"
    skip=()
    [ "$kind" != "$size" ] && skip=(--linear-skip)
    if [ "$kind" = refit ]; then
      case "$name" in
        mesbah-*) echo "real-jet-table.sh: $name: no refit (the shipped models read Tg, this jet measures Ts only)" >&2; continue ;;
      esac
      step "$name: the HyperDNN's refit" "$dir/train-npv-$size.log" \
        "$bin/appj" train --config c3 --init-from models/npv-c3 --refit "${skip[@]}" \
        --data "$dir/identified.jsonl" --out "$dir/npv-$size"
      step "$name: the DNN's refit" "$dir/train-dnn-$size.log" \
        "$bin/appj" train --config c3 --no-hyper --init-from models/neural-dnn --refit \
        "${skip[@]}" --data "$dir/identified.jsonl" --out "$dir/dnn-$size"
    else
      step "$name: training the $size HyperDNN" "$dir/train-npv-$size.log" \
        "$bin/appj" train --config "$kind" "${skip[@]}" --data "$dir/identified.jsonl" \
        --out "$dir/npv-$size"
      step "$name: training the $size DNN" "$dir/train-dnn-$size.log" \
        "$bin/appj" train --config "$kind" --no-hyper "${skip[@]}" \
        --data "$dir/identified.jsonl" --out "$dir/dnn-$size"
    fi
    echo "real-jet-table.sh: $name: every controller against the oracle ($size)..." >&2
    if ! "$bin/appj" oracle tracking --noise --plant "$file" --controller all "${config_args[@]}" \
      --model "$dir/npv-$size" --dnn-model "$dir/dnn-$size" --data "$dir/identified.jsonl" \
      --out "$dir/oracle-$size$tag" > "$dir/table-$size$tag.md" 2> "$dir/oracle-$size$tag.log"; then
      echo "real-jet-table.sh: $name: the oracle and the controllers ($size) failed; the last lines of $dir/oracle-$size$tag.log:" >&2
      tail -n 5 "$dir/oracle-$size$tag.log" >&2
      exit 1
    fi
    {
      echo "### $name (\`$file\`${reference:+, reference $reference}), networks $size${config:+, configuration $config}"
      echo
      echo "identification: $(grep -m1 '^recorded' "$dir/identify.log" || true)"
      echo
      cat "$dir/table-$size$tag.md"
      echo
    } >> "$out/table.md"
  done
done
cat "$out/table.md"
