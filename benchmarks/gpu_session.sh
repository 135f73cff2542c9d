#!/bin/bash
# The GPU work of one session, in phases (one device call each). Logs, CSVs and checkpoints
# are packed into $OUT/results.tar.gz after every step (what finished survives a timeout);
# benchmark rows go to $OUT/BENCHMARKS.md.
#   data    the paper-sized datasets (143 000 transitions per gait, benchmarks.collect rows) and
#           the networks trained on them (results.tar.gz: ck/GAIT/...)
#   predictor  level-field datasets (--height 0) and predictors trained on them (pck/GAIT)
#   union   both datasets per gait again and predictors trained on their union (uck/GAIT)
#   throughput  controller throughput (jump, batch 16384)
#   verify  batched verification cost (VERIFY_SIZES plans per call, default "1 64", on the plant
#           kinds VERIFY_PLANTS, default ideal, e.g. ideal,nominal)
#   xla_probe  per-call latency under each setting of XLA_PROBE ("|"-separated UNROLL:FLAGS: the
#           MPC's unroll, benchmarks.terrain --mpc-unroll, and the XLA flags, "default" for
#           none): physics alone on stones (batch 16, PROBE_STEPS steps, default 1 900: a
#           4-transition jump plan with its settle period; with unroll 1 only) and verification
#           calls of PROBE_SIZES plans (default "16 1600": one candidate on 16 plants, 100 of
#           them), randomized plants (each BENCHMARKS.md row names its XLA_FLAGS). Measured
#           2026-12-25 (H200): physics alone 19 416 steps/s (1.57 s for the 1 900 steps), a call
#           of 16 plans 4.86 s (compile 109 s); with +WHILE,+CONDITIONAL command buffers physics
#           18 358 steps/s, and the deadline stopped the verification call's compilation after
#           about 90 s (not measured); MPC unroll 25: 4.74 s. Run it alone: beside
#           cpu_search's 14 processes the same call compiled in 175 s
#   compare  benchmarks.terrain with COMPARE_ARGS (default "--sections verify --verify-sizes 16
#           --verify-plants randomized") on this tree, then on an earlier commit's package in
#           .base_tree/ run by this tree's benchmarks/, in one call on one card: the before and
#           after of a speed change, each row naming its commit. Make .base_tree here first (it
#           is not tracked; carry it): echo /.base_tree/ >> .git/info/exclude; mkdir -p
#           .base_tree && git archive COMMIT mjxplan assets/__init__.py assets/go2 | tar -x -C
#           .base_tree && echo COMMIT > .base_tree/COMMIT (add assets/checkpoints for sections
#           that load networks). Run 2026-12-25 (H200, COMMIT bb8eafc, by hand before the phase
#           existed): a call of 16 jump plans 3.66 s at bbf657f against 4.50 s
#   host_cores  verification on the card against the host's CPU cores (verify.split_across,
#           --verify-cores, the cores under JAX_PLATFORMS=cpu): one call of VERIFY_SIZES plans
#           both ways, then seeds HC_SEEDS one environment at a time with verification on
#           HC_SEARCH_CORES (default: all the cores, then 0, the card) (results.tar.gz:
#           host_cores_verify_card.txt, host_cores_verify.txt, hcN/)
#   cpu_search  search CLI runs on the machine's CPU cores beside the GPU phases after it: each
#           line of CS_JOBS (a file) is "TAG SEEDS OPTIONS...", run as python -m mjxplan.search
#           --env-seed SEEDS OPTIONS --out $R/cs/TAG (JAX_PLATFORMS=cpu, nice 10, one core each,
#           cores CS_FREE_CORES.. (default 2: the GPU process keeps cores 0 and 1)); an earlier
#           call's unpacked results.tar.gz given as CS_RESUME has its cs/ copied in first
#           (finished seeds are skipped). The phase does not wait; cpu_wait (last) does
#   cpu_wait  waits for cpu_search's runs until the deadline, packing every 30 s
#   sweep / heuristics  experiments.stone_size_sweep / experiments.heuristics until the
#           deadline, resumed from the committed CSVs in experiments/results/gpu
#           (results.tar.gz: exp/); EXP_ARGS adds options (say --max-rollouts 32)
#   experiments  both at once until the deadline: ten processes sharing the GPU (the sweep per
#           gait and adjustment, the grid per gait and alpha), appending to the same CSVs in
#           exp/; groups already complete in the committed CSVs end at once. EXP_SETTING
#           (default ideal: experiments/results/gpu) or realistic (issue 21: nominal plant,
#           K = 16, paper envelope; experiments/results/realistic, results.tar.gz: exp/ too).
#           EXP_SWEEP / EXP_GRID: which processes (below; default all ten); EXP_SPLIT=N:
#           each entry without a seed range as N processes, one per range of the seeds.
#           EXP_BATCH: searches in lock step per process (--batch-envs; default: up to 1024).
#           EXP_PLATFORM=cpu: the processes on the machine's CPU cores, one core each (below);
#           EXP_FREE_CORES=N leaves the first N cores to a GPU job beside them (say the rl
#           phase in a second chain), and then the processes run at nice 10.
#           Measured 2026-12-23 (H200, realistic, K = 1, no rollout cap, two calls): the
#           default's 600-700 searches per process finished 90 searches in all, because a
#           lock-step search verifies one candidate per round and a round is one call for
#           every search; realistic kin searches take up to 1 020 rollouts (rounds).
#           Measured again 2026-12-23 (H200, EXP_BATCH=32, nine processes, three calls of
#           530-560 s): 630 searches, but biased: a lock-step search advances one chunk per
#           round among its batch's, so it takes about EXP_BATCH times its own host time,
#           and one that needs more than a call is stopped and starts again in the next.
#           The GPU's rows took at most 396 s each (median 72 s, against 3.8 s on the CPU)
#           and only 15 of 630 were 10 000-iteration failures (14 % of the CPU's rows).
#           So for the long searches left: EXP_BATCH=4 and more processes, one per seed
#           range (EXP_SPLIT, or EXP_SWEEP / EXP_GRID entries with :SEEDS)
#   robustness  issue 21's plan robustness: the found plans of EXP_SETTING's CSVs (say
#           EXP_SETTING=realistic) re-verified on 64 fresh randomized plants
#           (experiments.robustness) until the deadline; ROB_ARGS: more options (say
#           "--batch-plans 128": a call of 128 x 64 rollouts)
#   search  benchmarks.search: seeds 0-99 in one process (jump, ratio 0.50, dyn + adjust,
#           alpha 0.2, beta 0.4), seeds 0-9 one at a time (per-environment wall time), with
#           8 and with 1 candidate per verification call
#   search_more  seeds 0-49 of the other variants of issue 7
#   robust_data  issue 20's networks, per gait of GAITS (default jump trot): the paper-sized
#           flat-ground set and a level-field set (--height 0), both on randomized plants (each
#           environment its own sample), the classifier trained on the first (jump) or the
#           level field (trot), the predictor on their union (jump) or the level field alone
#           (trot), as shipped before (run 2026-12-25, H100, about 8 minutes); RD_PPLANT: the
#           level-field set's plant (default randomized; nominal: a predictor of the plant verified on)
#           (results.tar.gz: rck/GAIT/...); the gaits run side by side
#   nominal_predictor  issue 20 item 4: predictors from nominal-plant data (per gait of NP_GAITS,
#           default jump): flat ground with commanded heights (NP_N) and a level field (NP_PN),
#           trained on their union (results.tar.gz: npck/GAIT) and on the level field (npck_level/GAIT)
#   install_robust  robust_data's networks copied over assets/checkpoints/GAIT (on the device's
#           copy), so that robust_search after it in the same call searches with them
#           (INSTALL_NETS: which, default "classifier predictor")
#   rl      issue 24's PPO training until the deadline (RL_STEPS, RL_RATIO, RL_LAYOUT, RL_ARGS),
#           resumed from RL_FROM (a run directory carried in; default none: fresh) (results.tar.gz:
#           ppo$RL_TAG/)
#   throughput_plants  issue 19's throughput row alone (jump, batch 8192, randomized and ideal)
#   plants  the plant issue's figures: controller accuracy on 256 random plans per gait on the
#           ideal, nominal and randomized plants; throughput, jump, batch 8192, randomized and
#           ideal plants; straight reference plans on stones, 400 seeds, nominal and randomized
#   robust_search  issue 20's search figures: paper envelope, ratio 0.50, nominal plant,
#           alpha 0.2, beta 0.4, adjustment, K = RS_K plants (default 16q12: 16 plants, 12 must
#           pass), per gait of RS_GAITS (default jump): seeds 0-99 in one process with dyn, seeds
#           0-9 one at a time (per-environment wall time), seeds 0-99 with kin (RS_STEPS);
#           RS_ARGS: more benchmarks.search options (e.g. "--batch-envs 100 --max-candidates 1")
#           results.tar.gz: rs/VARIANT/results.csv, rs1/VARIANT/results.csv (RS_TAG: a suffix
#           of those folders, for runs of other RS_ARGS in one call)
# Usage on the device machine: MJXPLAN_COMMIT=<the local HEAD> bash benchmarks/gpu_session.sh
# PHASE [PHASE...] (the device's copy of the tree reported the session's first commit,
# 710c0fa+dirty, for a tree at 882f629 on 2026-12-25)
export MJXPLAN_BENCHMARKS_MD=$OUT/BENCHMARKS.md PYTHONUNBUFFERED=1
R=/tmp/res; mkdir -p $R/exp
if [ "${EXP_SETTING:-ideal}" = realistic ]; then EXP_DIR=experiments/results/realistic
else EXP_DIR=experiments/results/gpu; fi
EXP_ARGS="--setting ${EXP_SETTING:-ideal} ${EXP_BATCH:+--batch-envs $EXP_BATCH} $EXP_ARGS"
# a warm machine keeps /tmp/res between calls: the experiment CSVs an earlier call of the same
# setting left there are kept, with the committed rows they lack added (line by line); those of
# another setting go (each call returned its own in its archive)
[ "$(cat $R/exp/.setting 2>/dev/null)" != "${EXP_SETTING:-ideal}" ] && rm -f $R/exp/*.csv
echo "${EXP_SETTING:-ideal}" > $R/exp/.setting
for f in $EXP_DIR/*.csv; do
  [ -f "$f" ] || continue
  g=$R/exp/${f##*/}
  if [ -f $g ]; then awk '!seen[$0]++' $g $f > $g.$$ && mv $g.$$ $g; else cp $f $g; fi
done
# written aside (one name per process: phases pack from parallel chains) and moved, so a
# call stopped mid-pack still returns the last whole archive
pack() { tar czf $OUT/.results.$BASHPID -C $R . && mv $OUT/.results.$BASHPID $OUT/results.tar.gz; }
# seconds left before DEADLINE (default 570 s after the start: the device call's limit is 600)
# (at least 1: timeout 0 would mean no limit)
left() { local l=$(( ${DEADLINE:-570} - SECONDS )); echo $(( l > 1 ? l : 1 )); }
# predictor_sets GAIT LOG FLAT_N FLAT_DIR LEVEL_N LEVEL_DIR [collect options]: the predictors'
# two sets, flat ground with commanded heights (as the data phase's) and a level field
# (--height 0), logs $R/LOGcollect_GAIT.txt and $R/LOGpcollect_GAIT.txt
predictor_sets() {
  local g=$1 log=$2 fn=$3 fd=$4 ln=$5 ld=$6; shift 6
  timeout $(left) python3 -m mjxplan.collect --gait $g --transitions $fn --num-envs 16384 \
    --plan-length 9 --seed 0 --no-progress --out $fd "$@" > $R/${log}collect_$g.txt 2>&1
  timeout $(left) python3 -m mjxplan.collect --gait $g --transitions $ln --num-envs 16384 \
    --plan-length 8 --seed 5 --height 0 --no-progress --out $ld "$@" > $R/${log}pcollect_$g.txt 2>&1
}
nvidia-smi -L | tee $R/gpu.txt
GPU_PIN=()   # cpu_search sets it: the GPU phases after it keep the cores it leaves free
for phase in "$@"; do
case "$phase" in
data)
  for g in jump trot; do
    timeout 150 python3 -m benchmarks.collect --gait $g --transitions 143000 --num-envs 16384 \
      --plan-length 9 --seed 0 --no-progress --out /tmp/data/$g > $R/collect_$g.txt 2>&1
    timeout 140 python3 -m mjxplan.train --data /tmp/data/$g --out $R/ck/$g \
      > $R/train_$g.txt 2>$R/train_log_$g.txt
    pack
  done ;;
predictor)
  # predictor data on a level field (--height 0: commanded heights are then achieved, as on
  # stones), predictors only
  for g in jump trot; do
    timeout 120 python3 -m mjxplan.collect --gait $g --transitions 131072 --num-envs 16384 \
      --plan-length 8 --seed 5 --height 0 --no-progress --out /tmp/pdata/$g > $R/pcollect_$g.txt 2>&1
    timeout 120 python3 -m mjxplan.train --data /tmp/pdata/$g --out $R/pck/$g \
      --networks predictor > $R/ptrain_$g.txt 2>$R/ptrain_log_$g.txt
    pack
  done ;;
union)
  # predictors trained on the union of the flat-ground data with commanded heights (the data
  # phase's sets) and the level-field data (the predictor phase's): they are told how far a
  # target floats above the ground (networks.predict_transition above_ground)
  for g in ${UNION_GAITS:-jump trot}; do
    predictor_sets $g "" 143000 /tmp/data/$g 131072 /tmp/pdata/$g
    timeout $(left) python3 -m mjxplan.train --data /tmp/data/$g /tmp/pdata/$g --out $R/uck/$g \
      --networks predictor > $R/utrain_$g.txt 2>$R/utrain_log_$g.txt
    pack
  done ;;
throughput)
  timeout ${THROUGHPUT_S:-200} python3 -m benchmarks.controller --sections throughput --throughput-transitions 10 \
    --batch 16384 --throughput-gaits jump > $R/throughput.txt 2>&1; pack ;;
verify)
  timeout ${VERIFY_S:-150} python3 -m benchmarks.terrain --sections verify \
    --verify-sizes ${VERIFY_SIZES:-1 64} --verify-plants ${VERIFY_PLANTS:-ideal} > $R/verify.txt 2>&1; pack ;;
xla_probe)
  IFS='|' read -ra sets <<< "${XLA_PROBE:-1:default|1:--xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL}"
  nvidia-smi --query-gpu=name,driver_version --format=csv > $R/driver.txt 2>&1
  i=0
  for s in "${sets[@]}"; do
    u=${s%%:*}; f=${s#*:}; [ "$f" = default ] && f=""
    # physics alone once per flag set, with unroll 1 (the unroll is the MPC's)
    sec=verify; [ "$u" = 1 ] && sec=physics,verify
    XLA_FLAGS="$f" timeout $(left) "${GPU_PIN[@]}" python3 -m benchmarks.terrain --sections $sec \
      --batches 16 --steps ${PROBE_STEPS:-1900} --verify-sizes ${PROBE_SIZES:-16 1600} \
      --verify-plants randomized --mpc-unroll $u > $R/xla_probe_$i.txt 2>&1
    i=$((i + 1)); pack
  done ;;
compare)
  [ -f .base_tree/COMMIT ] || { echo "error: compare needs .base_tree/COMMIT (see the phase's comment)" >&2; exit 2; }
  rm -rf .base_tree/benchmarks && cp -r benchmarks .base_tree/
  CA=${COMPARE_ARGS:---sections verify --verify-sizes 16 --verify-plants randomized}
  timeout $(left) "${GPU_PIN[@]}" python3 -m benchmarks.terrain $CA > $R/compare_new.txt 2>&1; pack
  (cd .base_tree && MJXPLAN_COMMIT=$(cat COMMIT) timeout $(left) "${GPU_PIN[@]}" \
    python3 -m benchmarks.terrain $CA) > $R/compare_base.txt 2>&1; pack ;;
host_cores)
  # the same call of VERIFY_SIZES plans (default 16) on the card and split across the host's
  # cores (HC_CORES, default "0,16": 0 the card), then one environment at a time (HC_SEEDS,
  # default 0-9; jump, paper envelope, K = 16, quorum 12, at most 32 rollouts, the
  # randomized-large classifier) with its verification on the cores and on the card
  # Run 2026-12-25 (H200, jax 0.11.2): the card 3.74 s for 16 plans (compile 90 s); with the
  # CUDA backend loaded, the split across 16 CPU devices crashed (segmentation fault) in
  # benchmarks.terrain and in the search, so the cores' parts run under JAX_PLATFORMS=cpu
  # (the planner refuses verify_cores beside an accelerator); there 2 cores ran (2 plans,
  # 1.60 s a call); 16 under JAX_PLATFORMS=cpu are not tried yet
  timeout $(left) python3 -m benchmarks.terrain --sections verify --verify-sizes ${VERIFY_SIZES:-16} \
    --verify-plants randomized --verify-cores 0 > $R/host_cores_verify_card.txt 2>&1; pack
  JAX_PLATFORMS=cpu timeout $(left) python3 -m benchmarks.terrain --sections verify \
    --verify-sizes ${VERIFY_SIZES:-16} --verify-plants randomized \
    --verify-cores ${HC_CORES:-$(nproc)} > $R/host_cores_verify.txt 2>&1; pack
  HC="--gait jump --method dyn --adjust --kinematics paper --plant nominal --plants 16
      --plant-quorum 12 --max-rollouts 32 --alpha 0.2 --beta 0.4 --no-picture --batch-envs 1
      --networks assets/checkpoints/randomized-large/jump --env-seed ${HC_SEEDS:-0-9}"
  for c in ${HC_SEARCH_CORES:-$(nproc) 0}; do
    mkdir -p $R/hc$c
    plat=""; [ "$c" != 0 ] && plat=cpu
    JAX_PLATFORMS=$plat timeout $(left) python3 -m mjxplan.search $HC --verify-cores $c \
      --out $R/hc$c > $R/hc$c/log.txt 2>&1; rm -f $R/hc$c/*.json; pack
  done ;;
cpu_search)
  [ -f "$CS_JOBS" ] || { echo "error: CS_JOBS must name a job file, got '$CS_JOBS'" >&2; exit 2; }
  [ -n "$CS_RESUME" ] && [ -d $CS_RESUME/cs ] && mkdir -p $R/cs && cp -r $CS_RESUME/cs/. $R/cs/
  core=${CS_FREE_CORES:-2}; GPU_PIN=(taskset -c 0-$(( ${CS_FREE_CORES:-2} - 1 )))
  while read -r tag seeds opts; do
    [ -z "$tag" ] && continue
    mkdir -p $R/cs/$tag
    JAX_PLATFORMS=cpu timeout -k 20 $(left) nice -n 10 taskset -c $core python3 -m mjxplan.search \
      --env-seed $seeds $opts --out $R/cs/$tag --no-picture >> $R/cs/$tag/log.txt 2>&1 &
    core=$(( core + 1 < $(nproc) ? core + 1 : ${CS_FREE_CORES:-2} ))
  done < "$CS_JOBS" ;;
cpu_wait)
  while [ -n "$(jobs -r)" ]; do sleep 30; pack; done; wait; pack ;;
sweep)
  timeout $(left) python3 -m experiments.stone_size_sweep --out $R/exp $EXP_ARGS > $R/sweep.txt 2>&1
  pack ;;
heuristics)
  timeout $(left) python3 -m experiments.heuristics --out $R/exp $EXP_ARGS > $R/heuristics.txt 2>&1
  pack ;;
experiments)
  # no preallocation: the processes share the card's memory
  export XLA_PYTHON_CLIENT_PREALLOCATE=false
  T=$(left)
  # EXP_SWEEP: the sweep's processes, GAIT:METHODS[:SEEDS] each (SEEDS: say 50-99, so that a
  # CPU can take the others); EXP_GRID: the grid's, GAIT:ALPHA[:SEEDS] each (one process per alpha: a
  # lock-step batch advances its searches one after another on the host, and alpha 0.4
  # searches take about 90 iterations to a candidate); "none": no process of that script
  # EXP_SPLIT=N: an entry without :SEEDS runs as N processes, one per range of seeds 0-99
  # EXP_PLATFORM=cpu: the processes run on the machine's CPU cores instead (JAX_PLATFORMS=cpu),
  # each pinned to a core of its own (taskset, round robin) so that XLA's thread pools do not
  # oversubscribe them. Measured 2026-12-23 (H100, K = 1, EXP_BATCH=4 and 16, 15 and 8
  # processes, three calls): 63 searches in all; a jump kin search of one rollout took 16-50 s
  # there against 0.97 s (median) on the 2-core CPU, load average 45 on 16 cores: a
  # verification call is latency-bound on the GPU (about 2 s alone, more when processes share
  # the card), so small lock-step batches gain nothing from it
  [[ ${EXP_SPLIT:-1} =~ ^[1-9][0-9]*$ ]] ||
    { echo "error: EXP_SPLIT must be a positive integer, got '$EXP_SPLIT'" >&2; exit 2; }
  case "${EXP_PLATFORM:-gpu}" in
    gpu) ;;
    cpu) export JAX_PLATFORMS=cpu; unset XLA_PYTHON_CLIENT_PREALLOCATE ;;
    *) echo "error: EXP_PLATFORM must be gpu or cpu, got '$EXP_PLATFORM'" >&2; exit 2 ;;
  esac
  # EXP_FREE_CORES=N: cores 0..N-1 are left free (measured 2026-12-23, H100: the rl phase beside
  # 16 pinned processes on all 16 cores ran 31 000-32 000 steps/s against 72 000-77 000 alone)
  free=${EXP_FREE_CORES:-0}; cores=$(nproc)
  [[ $free =~ ^[0-9]+$ ]] && [ "$free" -lt "$cores" ] ||
    { echo "error: EXP_FREE_CORES must be an integer from 0 to $((cores - 1)), got '$free'" >&2; exit 2; }
  core=$free
  # the command prefix of the next process: taskset to the next core on the CPU (round robin
  # over cores free..cores-1, at nice 10 when cores are left free), none on the GPU
  pin() {
    PIN=()
    [ "${EXP_PLATFORM:-gpu}" = cpu ] && command -v taskset > /dev/null || return 0
    PIN=(taskset -c $core); core=$(( core + 1 < cores ? core + 1 : free ))
    [ "$free" -gt 0 ] && PIN=(nice -n 10 "${PIN[@]}")
  }
  split() {
    local s n=${EXP_SPLIT:-1} i
    for s in "$@"; do
      if [ "$s" = none ] || [ "$n" -le 1 ] || [ "$(tr -cd : <<< "$s")" != : ]; then echo "$s"
      else for ((i = 0; i < n; i++)); do echo "$s:$((100 * i / n))-$((100 * (i + 1) / n - 1))"; done
      fi
    done
  }
  for s in $(split ${EXP_SWEEP:-jump:kin,dyn jump:kin+adjust,dyn+adjust trot:kin,dyn trot:kin+adjust,dyn+adjust}); do
    [ "$s" = none ] && continue
    IFS=: read g m seeds <<< "$s"
    pin; timeout $T "${PIN[@]}" python3 -m experiments.stone_size_sweep --gaits $g --methods $m ${seeds:+--seeds $seeds} \
      --out $R/exp $EXP_ARGS > $R/sweep_${g}_${m}${seeds:+_$seeds}.txt 2>&1 &
  done
  for s in $(split ${EXP_GRID:-jump:0 jump:0.2 jump:0.4 trot:0 trot:0.2 trot:0.4}); do
    [ "$s" = none ] && continue
    IFS=: read g a seeds <<< "$s"
    pin; timeout $T "${PIN[@]}" python3 -m experiments.heuristics --gaits $g --alphas $a ${seeds:+--seeds $seeds} \
      --out $R/exp $EXP_ARGS > $R/heuristics_${g}_$a${seeds:+_$seeds}.txt 2>&1 &
  done
  while [ -n "$(jobs -r)" ]; do
    sleep 20; echo "$SECONDS s: $(cat $R/exp/*.csv | wc -l) rows" >> $R/progress.txt; pack
  done
  wait; pack ;;
search)
  B="python3 -m benchmarks.search --out /tmp/sb"
  timeout 240 $B --seeds 0-99 --variants jump:0.5:dyn:adjust:0.2:0.4 > $R/search_0-99.txt 2>&1
  pack
  timeout 150 $B --seeds 0-9 --batch-envs 1 --out /tmp/sb1 --variants jump:0.5:dyn:adjust:0.2:0.4 \
    > $R/search_0-9_single.txt 2>&1
  pack
  timeout 120 $B --seeds 0-9 --batch-envs 1 --max-candidates 1 --out /tmp/sb1k1 \
    --variants jump:0.5:dyn:adjust:0.2:0.4 > $R/search_0-9_single_k1.txt 2>&1
  cp -r /tmp/sb /tmp/sb1 /tmp/sb1k1 $R/ 2>/dev/null; pack ;;
plants)
  timeout ${ACC_S:-200} python3 -m benchmarks.controller --sections accuracy --plans 256 \
    > $R/accuracy.txt 2>&1; pack
  timeout ${THR_S:-150} python3 -m benchmarks.controller --sections throughput --batch 8192 \
    --throughput-gaits jump --plants randomized,ideal > $R/throughput.txt 2>&1; pack
  timeout ${REF_S:-150} python3 -m benchmarks.terrain --sections reference --plants nominal,randomized \
    > $R/reference.txt 2>&1; pack ;;
robust_data)
  # one chain per gait, the gaits side by side on the card (their compilations overlap)
  export XLA_PYTHON_CLIENT_PREALLOCATE=false
  for g in ${GAITS:-jump trot}; do (
    # (the trot on randomized plants takes the jump's plan ranges: collect.REALISTIC_PLANS)
    timeout $(left) python3 -m benchmarks.collect --gait $g --transitions ${RD_N:-143000} \
      --num-envs ${RD_ENVS:-16384} --plan-length 9 --seed 0 --plant randomized --out /tmp/rdata/$g \
      > $R/rcollect_$g.txt 2>&1
    pack
    timeout $(left) python3 -m benchmarks.collect --gait $g --transitions ${RD_PN:-131072} \
      --num-envs ${RD_ENVS:-16384} --plan-length 8 --seed 5 --height 0 --plant ${RD_PPLANT:-randomized} \
      --out /tmp/rpdata/$g \
      > $R/rpcollect_$g.txt 2>&1
    pack
    # as the shipped randomized classifiers: 15 epochs (later ones overfit the plant-noisy
    # labels), operating point 0.57 (success probability 0.8); the jump's on the flat-ground
    # set, the trot's on the level field (measured 2026-12-25: on the flat set's 10.8 %
    # successes the trot's had recall 0.011 at 0.57, AUC 0.845 on the level rows)
    if [ $g = jump ]; then cdata=/tmp/rdata/$g; pdata="/tmp/rdata/$g /tmp/rpdata/$g"
    else cdata=/tmp/rpdata/$g; pdata=/tmp/rpdata/$g; fi
    timeout $(left) python3 -m mjxplan.train --data $cdata --out $R/rck/$g \
      --networks classifier --epochs 15 --threshold 0.57 > $R/rtrain_$g.txt 2>$R/rtrain_log_$g.txt
    timeout $(left) python3 -m mjxplan.train --data $pdata --out $R/rpck/$g \
      --networks predictor > $R/rptrain_$g.txt 2>$R/rptrain_log_$g.txt
    pack
  ) & done
  wait; pack ;;
nominal_predictor)
  # issue 20 item 4 (jump): predictors of the plant verified on (nominal), from a flat-ground
  # set with commanded heights (as the data phase's) and a level-field set (--height 0), both
  # on the nominal plant; trained on their union (npck/GAIT) and on the level field alone
  # (npck_level/GAIT)
  for g in ${NP_GAITS:-jump}; do
    predictor_sets $g n ${NP_N:-143000} /tmp/ndata/$g ${NP_PN:-131072} /tmp/npdata/$g --plant nominal
    pack
    timeout $(left) python3 -m mjxplan.train --data /tmp/ndata/$g /tmp/npdata/$g --out $R/npck/$g \
      --networks predictor > $R/nptrain_$g.txt 2>$R/nptrain_log_$g.txt
    pack
    timeout $(left) python3 -m mjxplan.train --data /tmp/npdata/$g --out $R/npck_level/$g \
      --networks predictor > $R/nptrain_level_$g.txt 2>$R/nptrain_level_log_$g.txt
    pack
  done ;;
install_robust)
  # robust_data's networks in place of the shipped ones, for the phases after it in this call
  # place TRAIN_OUT NETWORK DEST METRICS_NAME: a finished train --out (its metrics.json
  # written) copied into the checkpoint directory DEST
  place() { [ -f $1/metrics.json ] || return 0; rm -rf $3/$2; cp -r $1/$2 $3/; cp $1/metrics.json $3/$4; }
  # INSTALL_NETS: which of them (default "classifier predictor"; "classifier" keeps the shipped
  # predictors, say the jump's nominal-plant one)
  nets=" ${INSTALL_NETS:-classifier predictor} "
  for g in ${GAITS:-jump trot}; do
    [[ $nets == *" classifier "* ]] && place $R/rck/$g classifier assets/checkpoints/$g metrics.json
    [[ $nets == *" predictor "* ]] && place $R/rpck/$g predictor assets/checkpoints/$g predictor_metrics.json
  done
  ls -la assets/checkpoints/* | tee $R/installed.txt ;;
robust_search)
  # RS_STEPS (default dyn single kin): seeds 0-99 with dyn, seeds 0-9 one at a time (dyn), seeds
  # 0-99 with kin. RS_RESUME: an earlier call's unpacked results.tar.gz in the working tree,
  # whose rs/ and rs1/ rows are kept and not searched again
  # RS_TAG: a suffix of the output folders and logs (rs$RS_TAG/, rs1$RS_TAG/), so that runs
  # with other RS_ARGS in the same call do not resume each other
  for d in rs$RS_TAG rs1$RS_TAG; do [ -n "$RS_RESUME" ] && [ -d $RS_RESUME/$d ] && mkdir -p $R/$d && cp -r $RS_RESUME/$d/. $R/$d/; done
  for g in ${RS_GAITS:-jump}; do
    for step in ${RS_STEPS:-dyn single kin}; do
      v=$g:0.5:${step/single/dyn}:adjust:0.2:0.4:paper:${RS_K:-16q12}
      if [ $step = single ]; then
        timeout -k 20 $(left) "${GPU_PIN[@]}" python3 -m benchmarks.search --out $R/rs1$RS_TAG --seeds 0-9 --batch-envs 1 \
          --variants $v $RS_ARGS > $R/rsearch_${g}_single$RS_TAG.txt 2>&1
      else
        timeout -k 20 $(left) "${GPU_PIN[@]}" python3 -m benchmarks.search --out $R/rs$RS_TAG --seeds 0-99 --variants $v \
          $RS_ARGS > $R/rsearch_${g}_$step$RS_TAG.txt 2>&1
      fi
      pack
    done
  done ;;
throughput_plants)
  timeout ${THR_S:-150} python3 -m benchmarks.controller --sections throughput --batch 8192 \
    --throughput-gaits jump --plants randomized,ideal > $R/throughput.txt 2>&1; pack ;;
rl)
  # issue 24's PPO policy, resumed from RL_FROM when given
  # (stage RL_RATIO / RL_LAYOUT, default big stones everywhere, up to RL_STEPS in all)
  # RL_FROM: the run directory resumed (default none: a fresh run; a run another call returned
  # comes back in its archive and can be carried in, e.g. runs/ppo_flat);
  # RL_ARGS: more mjxplan.rl.train options (e.g. "--off-top-margin 0.01"; the runs so far and
  # the next one: the README's RL section)
  # RL_TAG: a suffix of the run directory and log (ppo$RL_TAG/), for runs side by side; a warm
  # machine's earlier run of the same tag is resumed, not overwritten by RL_FROM
  P=$R/ppo$RL_TAG; F=${RL_FROM:-none}; mkdir -p $P
  [ "$F" != none ] && [ ! -f $P/metrics.json ] && cp -r $F/. $P/ 2>/dev/null
  timeout $(left) python3 -m mjxplan.rl.train --out $P --steps ${RL_STEPS:-50000000} \
    --ratio ${RL_RATIO:-0.9} --layout ${RL_LAYOUT:-everywhere} $RL_ARGS > $R/rl_train$RL_TAG.txt 2>&1
  pack ;;
robustness)
  for f in stone_size_sweep heuristics; do
    [ -f $R/exp/$f.csv ] && timeout $(left) python3 -m experiments.robustness \
      --results $R/exp/$f.csv $ROB_ARGS > $R/robustness_$f.txt 2>&1
    pack
  done ;;
search_more)
  B="python3 -m benchmarks.search --out /tmp/sb"
  timeout ${MORE_S:-400} $B --seeds 0-49 --variants jump:0.7:dyn:adjust:0.2:0.4 trot:0.5:dyn:adjust:0.2:0.4 \
    jump:0.5:kin:adjust:0.2:0.4 > $R/search_more.txt 2>&1
  cp -r /tmp/sb /tmp/sb1 $R/ 2>/dev/null; pack ;;
esac
done
