#!/usr/bin/env bash
# The paper's study (Scenarios I, II, III x schemes x 3 seeds), resumable: a re-run skips the runs
# whose tables are already under results/<scale>/ and continues an interrupted one from its
# checkpoints. docs/results.md has the scales, the wall times and the claims table.
#
#   launch/study.sh                                   # scale "study" on this machine, local Ray, one run at a time
#   launch/study.sh --ray serial --jobs 2             # the same, two serial runs side by side (2 cores)
#   launch/study.sh --parts s2 --seeds 0 --dry-run    # list what is left to run
#   CLUSTER=1 launch/study.sh --scale paper           # the same driver as a Ray job on a cluster (launch/submit.sh)
# Then: fleet-ray-report results/<scale> --out <folder>
#
# Arguments are `python -m fleet_ray.study` flags (--help lists them). With CLUSTER=1 the driver runs
# on the cluster, every fleet run on ray=cluster, and run folders and results go under
# FLEET_RAY_OUTPUTS there (launch/submit.sh reads RAY_DASHBOARD, FLEET_RAY_OUTPUTS, SUBMIT_ARGS).
set -euo pipefail
cd "$(dirname "$0")/.."
if [ "${CLUSTER:-0}" = 1 ]; then
    STUDY=1 exec launch/submit.sh "$@"
fi
exec python -m fleet_ray.study "$@"
