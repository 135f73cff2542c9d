#!/bin/bash
# The GPU work of issues 5 and 6 in one device call: the paper-sized datasets, the shipped
# checkpoints, and the closed-loop target-adjustment comparison (results under $OUT).
export MJXPLAN_BENCHMARKS_MD=$OUT/BENCHMARKS.md PYTHONUNBUFFERED=1
nvidia-smi -L
for g in jump trot; do
  timeout 220 python3 -m benchmarks.collect --gait $g --transitions 143000 --num-envs 8192 \
    --plan-length 18 --seed 0 --out /tmp/data/$g 2>&1 | tee $OUT/collect_$g.txt
  timeout 200 python3 -m mjxplan.train --data /tmp/data/$g --out /tmp/ck/$g --epochs ${EPOCHS:-60} \
    2>$OUT/train_log_$g.txt | tee $OUT/train_$g.txt
done
tar czf $OUT/checkpoints.tar.gz -C /tmp/ck .
timeout 200 python3 -m benchmarks.controller --sections adjustment --checkpoints /tmp/ck --plans 256
