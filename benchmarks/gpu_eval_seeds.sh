#!/usr/bin/env bash
# The 360-trial protocol repeated over trial seeds on one lent card: how much a table moves when only the
# draw of episodes and crowd noise changes (train/eval.py --seed), for a checkpoint and the baselines.
# usage: bash benchmarks/gpu_eval_seeds.sh OUT_DIR "SEEDS" METHOD...
#   METHOD: a checkpoint path, or baseline:NAME (freeze | follow | social_force | dwa), optionally with
#   parameters, baseline:NAME:KEY=VALUE+KEY=VALUE (train/eval.py --baseline_param; values as JSON, e.g. speeds_mps=[0.3,0.6];
#   the run is named NAME_KEY=VALUE_...).
#   The first run compiles the kernels; the rest run at once (one process each, the card holds them all).
#   Everything is packed into OUT_DIR/eval_seeds.tgz (a lent card returns only a few files per call).
#   EXTRA="--set k=v ..." is passed to every run; DEVICE and TRIALS change the device and trial count (a CPU check).
set -u
dest=$1; seeds=$2; shift 2
mkdir -p "$dest"
out=/tmp/warpcrowd_eval_seeds; rm -rf "$out"; mkdir -p "$out"
run() {  # run METHOD SEED
  local m=$1 s=$2 name src
  if [ "${m#baseline:}" != "$m" ]; then
    local b=${m#baseline:} kv; name=${b%%:*}; src=(--baseline "$name")
    if [ "$b" != "$name" ]; then
      IFS=+ read -r -a kv <<< "${b#*:}"
      for p in "${kv[@]}"; do src+=(--baseline_param "$p"); done
      name=${name}_$(echo "${b#*:}" | tr '+,[]' '__()' )
    fi
  else name=$(basename "$(dirname "$m")"); src=(--checkpoint "$m"); fi
  # shellcheck disable=SC2086  # EXTRA is meant to split
  timeout --signal=INT 240 python train/eval.py "${src[@]}" --device "${DEVICE:-cuda}" --trials "${TRIALS:-360}" --seed "$s" --no_progress \
    ${EXTRA:-} --out "$out/${name}_seed$s.json" > "$out/${name}_seed$s.log" 2>&1
}
first=1
for m in "$@"; do for s in $seeds; do
  if [ $first = 1 ]; then run "$m" "$s"; first=0; else run "$m" "$s" & fi
done; done
wait
for f in "$out"/*.log; do echo "== $(basename "$f" .log)"; grep -A4 "^Density" "$f" | tail -3 | cut -c1-40; done
tar -czf "$dest/eval_seeds.tgz" -C "$out" .
