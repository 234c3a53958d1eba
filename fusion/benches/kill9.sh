#!/usr/bin/env bash
# Crash safety of `mipslam slam` and `mipslam fuse`: SIGKILL at random moments, resume, compare.
#
#   fusion/benches/kill9.sh [KILLS] [FRAMES] [SEED] [slam|fuse]
#
# Synthesises a small room0 sequence (FRAMES frames at 160x91, default 24; with its radio
# channel for fuse), runs `mipslam slam` (or `fuse`, the default being slam) on it
# uninterrupted, then KILLS times (default 5): starts the same run with a checkpoint every
# 2 frames, kills it with SIGKILL after a random delay (seeded by SEED, default 1; between 2 s
# and 90 % of the uninterrupted run's wall time), resumes it with `--resume` (killing the resume too
# when the next delay falls inside it, then resuming again), and compares the finished run's
# traj_est.txt, traj_est_tum.txt, keyframes.txt and map.ply (for fuse also the fused, radio and
# visual trajectories, alignment.json, fused_map.json and fusion.log) byte for byte with the
# uninterrupted run's. Prints one line per kill and exits non-zero on the first difference.
# Needs a release build (cargo build --release -p fusion) and lavapipe.
set -euo pipefail
KILLS=${1:-5}
FRAMES=${2:-24}
SEED=${3:-1}
MODE=${4:-slam}
case "$MODE" in slam|fuse) ;; *) echo "kill9: mode $MODE: expected slam or fuse" >&2; exit 2 ;; esac
ROOT=$(cd "$(dirname "$0")/../.." && pwd)
BIN=${MIPSLAM:-$ROOT/target/release/mipslam}
[ -x "$BIN" ] || { echo "kill9: no $BIN (cargo build --release -p fusion)" >&2; exit 2; }
export MIPSLAM_ADAPTER=${MIPSLAM_ADAPTER:-cpu}
WORK=$(mktemp -d -t mipslam-kill9.XXXXXX)
trap 'rm -rf "$WORK"' EXIT
RANDOM=$SEED
MAP='{"map": {"iterations": 10, "first_iterations": 40}}'
if [ "$MODE" = slam ]; then
  echo "$MAP" > "$WORK/config.json"
  RADIO=--no-radio
  # A resumed slam run takes its configuration from the checkpoint.
  RESUME_FLAGS=()
  FILES="traj_est.txt traj_est_tum.txt keyframes.txt map.ply"
else
  echo "{\"slam\": $MAP}" > "$WORK/config.json"
  RADIO=
  # A resumed fused run is given the same flags (the manifest refuses others).
  RESUME_FLAGS=(--config "$WORK/config.json")
  FILES="traj_est.txt traj_est_tum.txt keyframes.txt map.ply traj_fused_tum.txt traj_radio_tum.txt traj_visual_tum.txt alignment.json fused_map.json fusion.log"
fi
"$BIN" synth --preset room0 --frames "$FRAMES" --scale 0.1334 --spp 2 $RADIO --out "$WORK/seq" > /dev/null
run() { "$BIN" "$MODE" "$WORK/seq" --quiet "$@" > /dev/null 2>&1; }
t0=$(date +%s.%N)
run --out "$WORK/full" --config "$WORK/config.json" --checkpoint-every 2
full_s=$(awk -v a="$t0" -v b="$(date +%s.%N)" 'BEGIN { printf "%.1f", b - a }')
echo "kill9: uninterrupted $MODE run of $FRAMES frames in ${full_s} s"
# Kills land between 2 s and 90 % of the uninterrupted run's time (a later one often finds the
# run finished: no resume to test).
delay() { awk -v r="$RANDOM" -v t="$full_s" 'BEGIN { printf "%.2f", 2 + r / 32767 * (0.9 * t - 2) }'; }
for k in $(seq 1 "$KILLS"); do
  dir="$WORK/run$k"
  d=$(delay)
  "$BIN" "$MODE" "$WORK/seq" --out "$dir" --config "$WORK/config.json" --checkpoint-every 2 --quiet > /dev/null 2>&1 &
  pid=$!
  sleep "$d"
  killed=0
  if kill -9 "$pid" 2> /dev/null; then killed=1; fi
  wait "$pid" 2> /dev/null || true
  resumes=0
  # Resume until it finishes; the first resume may be killed as well.
  while [ ! -f "$dir/map.ply" ] || [ "$killed" = 1 ]; do
    [ -d "$dir" ] && ls "$dir" | grep -q '^checkpoint-' || { echo "kill9: kill $k after $d s: no checkpoint yet, starting over"; rm -rf "$dir"; run --out "$dir" --config "$WORK/config.json" --checkpoint-every 2; killed=0; break; }
    resumes=$((resumes + 1))
    if [ "$resumes" = 1 ] && [ $((RANDOM % 2)) = 1 ]; then
      d2=$(awk -v r="$RANDOM" 'BEGIN { printf "%.2f", 1 + r / 32767 * 3 }')
      "$BIN" "$MODE" "$WORK/seq" --resume "$dir" "${RESUME_FLAGS[@]}" --checkpoint-every 2 --quiet > /dev/null 2>&1 &
      pid=$!
      sleep "$d2"
      if kill -9 "$pid" 2> /dev/null; then killed=1; echo "kill9: kill $k: the resume killed too after $d2 s"; else killed=0; fi
      wait "$pid" 2> /dev/null || true
      continue
    fi
    run --resume "$dir" "${RESUME_FLAGS[@]}" --checkpoint-every 2
    killed=0
  done
  for f in $FILES; do
    if ! cmp -s "$WORK/full/$f" "$dir/$f"; then
      echo "kill9: kill $k after $d s: $f differs from the uninterrupted run" >&2
      exit 1
    fi
  done
  cps=$(ls "$dir" | grep -c '^checkpoint-' || true)
  echo "kill9: kill $k after $d s, $resumes resume(s): $FILES identical; $cps checkpoint folder(s) left"
done
echo "kill9: $KILLS kills of $MODE, every resumed run byte-identical"
