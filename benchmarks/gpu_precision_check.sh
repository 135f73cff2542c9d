export MJXPLAN_BENCHMARKS_MD=$OUT/BENCHMARKS.md PYTHONUNBUFFERED=1
timeout 130 python3 -m benchmarks.collect --gait trot --transitions 143000 --num-envs 8192 --plan-length 18 --seed 0 --out /tmp/data2/trot 2>&1 | tee $OUT/collect_trot.txt
timeout 60 python3 -m mjxplan.train --data /tmp/data2/trot --out /tmp/ck2/trot --epochs 40 2>/dev/null | tee $OUT/train_trot.txt
cp /tmp/ck2/trot/metrics.json $OUT/metrics_trot.json; tar czf $OUT/checkpoints_trot.tar.gz -C /tmp/ck2 .
timeout 100 python3 -m benchmarks.terrain --sections verify
