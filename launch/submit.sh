#!/usr/bin/env bash
# Submit the entry point to a Ray cluster as a job: the repository is uploaded as the job's
# working dir, the driver runs `python -m fleet_ray.train preset=$PRESET ray=cluster "$@"`.
#
#   launch/submit.sh scenario=s2_suburban algo=shared fleet.size=10          # PRESET=smoke
#   PRESET=paper launch/submit.sh scenario=s3_adaptation
#   PRESET=paper launch/submit.sh -m fleet.size=1,5,10 algo=individual,shared seed=0,1,2
#
# Environment:
#   RAY_DASHBOARD      the cluster's dashboard / Jobs API (default http://127.0.0.1:8265;
#                      `ray dashboard launch/cluster.yaml` forwards a cloud head there)
#   PRESET             smoke | quick | paper (default smoke)
#   FLEET_RAY_OUTPUTS  where the run folders go on the cluster (default /home/ray/fleet_ray_runs)
#   SUBMIT_ARGS        extra `ray job submit` flags, e.g. "--no-wait --submission-id s2-n10"
#   STUDY=1            submit the study driver instead (launch/study.sh does): the arguments are
#                      `python -m fleet_ray.study` flags, its run folders and results go under FLEET_RAY_OUTPUTS
# Token auth (Ray 2.60, docs/usage.md): the client needs RAY_AUTH_MODE=token (set here when
# unset) and the cluster's token in RAY_AUTH_TOKEN, RAY_AUTH_TOKEN_PATH or ~/.ray/auth_token.
set -euo pipefail
cd "$(dirname "$0")/.."
RAY_DASHBOARD="${RAY_DASHBOARD:-http://127.0.0.1:8265}"
PRESET="${PRESET:-smoke}"
OUTPUTS="${FLEET_RAY_OUTPUTS:-/home/ray/fleet_ray_runs}"
export RAY_AUTH_MODE="${RAY_AUTH_MODE:-token}"
RUNTIME_ENV=$(cat <<JSON
{"env_vars": {"FLEET_RAY_OUTPUTS": "${OUTPUTS}"},
 "excludes": [".git", ".venv", "outputs", "multirun", "**/__pycache__", "*.egg-info", ".pytest_cache"]}
JSON
)
if [ "${STUDY:-0}" = 1 ]; then
    cmd=(python -m fleet_ray.study --ray cluster --outputs "$OUTPUTS" --results "$OUTPUTS/results" "$@")
else
    # Hydra wants -m/--multirun before the overrides.
    flags=(); overrides=()
    for a in "$@"; do case "$a" in -m|--multirun) flags+=("$a") ;; *) overrides+=("$a") ;; esac; done
    cmd=(python -m fleet_ray.train ${flags[@]+"${flags[@]}"} "preset=$PRESET" ray=cluster
         ${overrides[@]+"${overrides[@]}"})
fi
# shellcheck disable=SC2086  # SUBMIT_ARGS is a list of flags
exec ray job submit --address "$RAY_DASHBOARD" --working-dir . --runtime-env-json "$RUNTIME_ENV" \
    ${SUBMIT_ARGS:-} -- "${cmd[@]}"
