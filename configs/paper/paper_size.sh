#!/bin/sh
# The paper at its own size (L = 115 um, 192^3 for the full model, 1255 tracers), every
# configs/paper scene, 3 seeds, 4 s each, one `squirmsim sweep` per scene:
#
#   nice -n 19 sh configs/paper/paper_size.sh runs/paper_size
#
# The fast method (docs/fast_method.md, its error measured there) for every scene, phi_0
# included (no species there sets its width: the scene gives it, solver.fast_width); the
# full model only as spot checks, where FCM_SCENES names them (runs/.../fcm_*; the
# reproduction's: FCM_SCENES="phi_0 phi_2.2 phi_10", hours on this machine).
# Two passes, seed 1 of every scene first, then seeds 2-3: a sweep cut short still covers
# every scene. Both passes are one queue of jobs, costliest first (seed 1 of each scene,
# then each scene's seeds 2-3 one after the other), taken by LANES lanes (default 2) of
# THREADS-thread runs (default 1: two 1-thread runs get more steps out of 2 cores than one
# 2-thread run): a lane takes the next job as soon as its last one ends, so the lanes end
# within a job of each other and the second pass starts while the first's last runs go on.
# A scene's seeds 2-3 stay in one lane: two sweeps of one folder would wait on each other's
# runs. SEEDS (3) / SCENES / FCM_SCENES pick subsets. Idempotent (rerun to resume: complete
# runs are skipped, interrupted ones resume bitwise from their checkpoints). Each
# invocation's wall time goes into DIR/study.json (wall_s summed over the invocations,
# the runs done, the commit). Then: python configs/paper/paper_size_report.py DIR docs/reproduction.
set -eu
out=${1:-runs/paper_size}
here=$(dirname "$0")
mkdir -p "$out"
t0=$(date +%s)
# costliest first (one-thread steps: phi_15 0.24 s ... phi_0 0.04 s)
fast_scenes=${SCENES:-"phi_15 phi_10 phi_5 chlamy_beta_0.12_2.2 chlamy_beta_0.5_2.2 case_i_passive_2.2 phi_2.2 case_ii_noflow_2.2 phi_0.8 steady_beta_0.12_2.2 phi_0.4 phi_1.6 phi_0"}
fcm_scenes=${FCM_SCENES:-}

sweep() {  # method scene seeds [sweep options...]
    sw_m=$1 sw_s=$2 sw_n=$3
    shift 3
    if [ "$sw_m" = fast ]; then
        squirmsim sweep "$here/$sw_s.toml" --seeds "$sw_n" -o "$out/fast_$sw_s" "$@" --set 'solver.method="fast"' || true
    else
        squirmsim sweep "$here/$sw_s.toml" --seeds "$sw_n" -o "$out/fcm_$sw_s" "$@" || true
    fi
}

# the queue: one job a line, "method scene seeds"; seed 1 of every scene, then the rest
queue=$(mktemp -d "${TMPDIR:-/tmp}/paper_size.XXXXXX")
trap 'rm -rf "$queue"' EXIT
# shellcheck disable=SC2086
{
    for s in $fast_scenes; do echo "fast $s 1"; done
    for s in $fcm_scenes; do echo "fcm $s 1"; done
    if [ "${SEEDS:-3}" -gt 1 ]; then
        for s in $fast_scenes; do echo "fast $s ${SEEDS:-3}"; done
        for s in $fcm_scenes; do echo "fcm $s ${SEEDS:-3}"; done
    fi
} >"$queue/jobs"

lane() {  # take the queue's jobs in order, each claimed by the first lane to mkdir its claim
    ln_k=0
    while read -r ln_m ln_s ln_n; do
        ln_k=$((ln_k + 1))
        mkdir "$queue/claim.$ln_k" 2>/dev/null || continue
        sweep "$ln_m" "$ln_s" "$ln_n" --workers 1 --threads "${THREADS:-1}" </dev/null  # the loop's stdin is the queue
    done <"$queue/jobs"
}

ln_i=0
while [ "$ln_i" -lt "${LANES:-2}" ]; do
    lane &
    ln_i=$((ln_i + 1))
done
wait

python "$here/study_time.py" "$out" "$t0" "$(date +%s)"
