#!/bin/bash
# The GPU work of issues 5 and 6 in one device call: the paper-sized datasets and the shipped
# checkpoints (results under $OUT; checkpoints as $OUT/checkpoints.tar.gz).
export MJXPLAN_BENCHMARKS_MD=$OUT/BENCHMARKS.md PYTHONUNBUFFERED=1
nvidia-smi -L
for g in jump trot; do
  timeout ${COLLECT_TIMEOUT:-140} python3 -m benchmarks.collect --gait $g --transitions 143000 \
    --num-envs 8192 --plan-length 18 --seed 0 --out /tmp/data/$g 2>&1 | tee $OUT/collect_$g.txt
  timeout ${TRAIN_TIMEOUT:-70} python3 -m mjxplan.train --data /tmp/data/$g --out /tmp/ck/$g \
    --epochs ${EPOCHS:-40} 2>$OUT/train_log_$g.txt | tee $OUT/train_$g.txt
  cp /tmp/ck/$g/metrics.json $OUT/metrics_$g.json
  tar czf $OUT/checkpoints.tar.gz -C /tmp/ck .
done
