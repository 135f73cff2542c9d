#!/bin/bash
# The GPU work of one session, in phases (one device call each; results under $OUT):
#   data   the paper-sized datasets (143 000 transitions per gait, benchmarks.collect rows) and the
#          checkpoints trained on them ($OUT/checkpoints.tar.gz)
#   bench  controller throughput (jump, batch 16384) and batched verification cost (64 vs 1 plan)
# Usage on the device machine: bash benchmarks/gpu_session.sh data|bench
export MJXPLAN_BENCHMARKS_MD=$OUT/BENCHMARKS.md PYTHONUNBUFFERED=1
set -o pipefail
nvidia-smi -L
case "$1" in
data)
  for g in jump trot; do
    timeout 150 python3 -m benchmarks.collect --gait $g --transitions 143000 --num-envs 16384 \
      --plan-length 9 --seed 0 --out /tmp/data/$g 2>&1 | tee $OUT/collect_$g.txt
    timeout 140 python3 -m mjxplan.train --data /tmp/data/$g --out /tmp/ck/$g \
      2>$OUT/train_log_$g.txt | tee $OUT/train_$g.txt
    tar czf $OUT/checkpoints.tar.gz -C /tmp/ck .
  done ;;
bench)
  timeout 330 python3 -m benchmarks.controller --sections throughput --throughput-transitions 10 \
    --batch 16384 --throughput-gaits jump 2>&1 | tee $OUT/throughput.txt
  timeout 200 python3 -m benchmarks.terrain --sections verify 2>&1 | tee $OUT/verify.txt ;;
esac
