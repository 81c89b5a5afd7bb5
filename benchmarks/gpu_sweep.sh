#!/usr/bin/env bash
# All GPU measurements of one lent-card call, in priority order; each stops at its own time limit and
# writes its JSON into $1 (results are kept per point, so a cut-short step still reports what it measured).
# The JSON files are packed into OUT_DIR/sweep.tgz after every step (a lent card returns only a few files).
# usage: bash benchmarks/gpu_sweep.sh OUT_DIR TOTAL_BUDGET_S
#   ONLY="name ..." runs just those steps (in this file's order), e.g. ONLY="profile parking" for a short call.
set -u
. "$(dirname "$0")/warp_log.sh"
dest=$1; budget=$2
out=/tmp/sweep; mkdir -p $out
start=$(date +%s)
# the card's model word ("NVIDIA H100 80GB HBM3" -> h100, "NVIDIA H200" -> h200): the first word with a digit after the vendor
tag=$(python3 -c "import torch; n=torch.cuda.get_device_name(0).split(); print(next(w for w in n[1:] if any(c.isdigit() for c in w)).lower().split('-')[0])" 2>/dev/null || echo gpu)
step() {  # step NAME LIMIT_S command...
  local name=$1 limit=$2; shift 2
  if [ -n "${ONLY:-}" ] && [[ " $ONLY " != *" $name "* ]]; then return; fi
  local left=$(( budget - ($(date +%s) - start) ))
  if [ "$left" -lt 20 ]; then echo "== skip $name (budget spent)"; return; fi
  [ "$limit" -gt "$left" ] && limit=$left
  echo "== $name (limit ${limit}s, $(( $(date +%s) - start ))s in)"
  timeout --signal=INT "$limit" "$@" 2>&1 | drop_module_loads | grep -v "it/s\]$" | tail -n 25
  tar -czf "$dest/sweep.tgz" -C $out .
}
T=benchmarks/throughput.py
# compile every kernel module once on the fresh machine (a cold cache took > 90 s in the first sweep)
step warmup     240 python $T --num_envs 64 --density 1.0 --modes sim_depth train --train_iters 1 --steps 3
step train200   90 python $T --num_envs 200 --density 1.0 --modes sim_depth train --train_iters 5 --json $out/throughput_${tag}_200.json
step scaling    240 python $T --num_envs 256 1024 4096 8192 --density 1.0 --modes sim sim_depth --json $out/throughput_${tag}_scaling.json
step learner    150 python $T --num_envs 4096 --density 1.0 --modes train --learner fp32 bf16 compile --train_iters 3 --json $out/throughput_${tag}_learner.json
# per-kernel GPU time of eager control steps (Warp CUDA activity timing): which kernels hold the step back
# (as the first step of a fresh machine it also compiles every kernel module: hence its longer limit)
step profile    200 python $T --num_envs 4096 --density 1.0 --modes sim_depth --steps 5 --kernel_profile --json $out/throughput_${tag}_profile.json
# kinematic parking isolated on one card: the same points with parked slots solved like walkers
step parking    150 python $T --num_envs 4096 --density 1.0 --modes sim sim_depth --json $out/throughput_${tag}_parked_kinematic.json
step noparking  150 python $T --num_envs 4096 --density 1.0 --modes sim sim_depth --set physics.park_kinematic=false --json $out/throughput_${tag}_parked_solved.json
# the same profile with parked slots solved: which kernels kinematic parking shortens on the GPU (1.06x measured)
step profilenp  120 python $T --num_envs 4096 --density 1.0 --modes sim_depth --steps 5 --kernel_profile --set physics.park_kinematic=false --json $out/throughput_${tag}_profile_parked_solved.json
step trainscale 240 python $T --num_envs 256 1024 8192 --density 1.0 --modes train --train_iters 3 --json $out/throughput_${tag}_train_scaling.json
step density    80 python $T --num_envs 4096 --density 0.0 1.6 --modes sim_depth --json $out/throughput_${tag}_density.json
step iters      60 python $T --num_envs 4096 --density 1.0 --modes sim_depth --xpbd_iterations 2 --json $out/throughput_${tag}_iters2.json
for n in 1024 4096; do
  step depth$n  50 python benchmarks/depth_fps.py --num_worlds $n --peds 30 --device cuda --backend sensor_camera --bvh_update rebuild refit --scenario moved --repeats 3 --json $out/depth_fps_${tag}_$n.json
done
step soak       120 python benchmarks/soak.py --device cuda --num_envs 4096 --steps 250 --json $out/soak_${tag}.json
step maxworlds  300 python $T --num_envs 16384 32768 --density 1.0 --modes sim_depth --steps 5 --json $out/throughput_${tag}_maxworlds.json
step compile    200 python $T --num_envs 4096 --density 1.0 --modes train --learner compile --train_iters 3 --json $out/throughput_${tag}_learner_compile.json
nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv > $out/card.csv
tar -czf "$dest/sweep.tgz" -C $out .
echo "total $(( $(date +%s) - start ))s"
