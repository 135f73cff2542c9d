#!/bin/bash
# The GPU measurements of issues 3 and 4 in one device call (writes under $OUT).
# Usage on the device machine: bash benchmarks/gpu_issue3_4.sh
export MJXPLAN_BENCHMARKS_MD=$OUT/BENCHMARKS.md PYTHONUNBUFFERED=1
nvidia-smi -L
T="timeout 200"
$T python3 -m benchmarks.physics --batches 1 --robot-steps 1000 --repeats 2
$T python3 -m benchmarks.physics --batches 4096 16384 --robot-steps 4000000 --repeats 2
$T python3 -m benchmarks.controller --sections throughput --throughput-transitions 6 --batch 4096 16384 --throughput-gaits jump
$T python3 -m benchmarks.terrain --sections verify
$T python3 -m benchmarks.terrain --sections reference
$T python3 -m benchmarks.controller --sections throughput --throughput-transitions 6 --batch 16384 --throughput-gaits trot
