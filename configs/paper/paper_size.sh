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
# every scene. The first pass runs two lanes of scenes side by side, one 1-thread run
# each (two 1-thread runs get more steps out of 2 cores than one 2-thread run), the
# scenes dealt to the lanes costliest first so that both end together; the second runs
# each scene's seeds 2 and 3 side by side (--workers 2). WORKERS and THREADS override the
# second pass's; SCENES / FCM_SCENES pick subsets. Idempotent (rerun to resume: complete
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

lane() {  # lane k of 2: the k-th, then every scene dealt to it by a snake (A B B A A B ...)
    ln_k=$1 ln_m=$2
    shift 2
    ln_i=0
    for ln_s in "$@"; do
        case $((ln_i % 4)) in 0 | 3) ln_mine=0 ;; *) ln_mine=1 ;; esac
        if [ "$ln_mine" = "$ln_k" ]; then
            sweep "$ln_m" "$ln_s" 1 --workers 1 --threads 1
        fi
        ln_i=$((ln_i + 1))
    done
}

# pass 1: seed 1 of every scene, two lanes (word splitting of the lists is intended)
# shellcheck disable=SC2086
{ lane 0 fast $fast_scenes; lane 0 fcm $fcm_scenes; } &
# shellcheck disable=SC2086
{ lane 1 fast $fast_scenes; lane 1 fcm $fcm_scenes; } &
wait
# pass 2: seeds 2 and 3 of each scene side by side
par="--workers ${WORKERS:-2}"
[ -n "${THREADS:-}" ] && par="$par --threads $THREADS"
# shellcheck disable=SC2086
for s in $fast_scenes; do sweep fast "$s" "${SEEDS:-3}" $par; done
# shellcheck disable=SC2086
for s in $fcm_scenes; do sweep fcm "$s" "${SEEDS:-3}" $par; done

python "$here/study_time.py" "$out" "$t0" "$(date +%s)"
