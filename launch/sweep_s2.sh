#!/usr/bin/env bash
# The paper's Scenario II sweep (Fig. scenario2results / scenario2computation / scenario2performance):
# fleet sizes 1..20 x the four schemes x seeds, on the suburban route set.
#
# On a Ray cluster (default): one job per (scheme, fleet size), each a Hydra multirun over the
# seeds, submitted without waiting so the autoscaler can run them side by side:
#   PRESET=paper launch/sweep_s2.sh
# On this machine instead (one Hydra multirun, jobs one after another, embedded Ray):
#   LOCAL=1 PRESET=quick SIZES=1,2,5 SEEDS=0 launch/sweep_s2.sh
# Then: fleet-ray-report <the multirun folders> --out report_s2
#
# Environment: PRESET (default paper), SIZES (default 1,2,...,20), SCHEMES (default all four),
# SEEDS (default 0,1,2), LOCAL (1 = run here), plus what launch/submit.sh reads. Extra
# arguments are passed on as Hydra overrides.
set -euo pipefail
cd "$(dirname "$0")/.."
PRESET="${PRESET:-paper}"
SIZES="${SIZES:-$(seq -s, 1 20)}"
SCHEMES="${SCHEMES:-individual,shared,impala,modified_impala}"
SEEDS="${SEEDS:-0,1,2}"

if [ "${LOCAL:-0}" = 1 ]; then
    exec python -m fleet_ray.train -m "preset=$PRESET" scenario=s2_suburban "fleet.size=$SIZES" \
        "algo=$SCHEMES" "seed=$SEEDS" "$@"
fi
IFS=, read -r -a sizes <<< "$SIZES"
IFS=, read -r -a schemes <<< "$SCHEMES"
stamp=$(date +%Y%m%d-%H%M%S)
for scheme in "${schemes[@]}"; do
    for n in "${sizes[@]}"; do
        SUBMIT_ARGS="--no-wait --submission-id s2-${scheme}-n${n}-${stamp}" PRESET="$PRESET" \
            launch/submit.sh -m scenario=s2_suburban "algo=$scheme" "fleet.size=$n" "seed=$SEEDS" \
            "ray.num_cpus_per_vehicle=1" "$@"
    done
done
echo "submitted $(( ${#schemes[@]} * ${#sizes[@]} )) jobs; watch them with: ray job list --address \${RAY_DASHBOARD:-http://127.0.0.1:8265}"
