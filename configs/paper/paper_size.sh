#!/bin/sh
# The paper at its own size (L = 115 um, 192^3 for the full model, 1255 tracers), every
# configs/paper scene, 3 seeds, 4 s each, one `squirmsim sweep` per scene:
#
#   nice -n 19 sh configs/paper/paper_size.sh runs/paper_size
#
# The fast method (docs/fast_method.md, its error measured there) for every scene with a
# swimming or rigid species; the full model for phi_0 (no large species: nothing for
# "fast" to set its grid by) and as the spot checks at 2.2 % and 10 % (runs/.../fcm_*).
# Two passes, seed 1 of every scene first, then seeds 2-3: a sweep cut short still covers
# every scene. The second pass runs seeds 2 and 3 side by side (--workers 2, one thread
# each: two 1-thread runs get more steps out of 2 cores than one 2-thread run). WORKERS
# and THREADS override that; SCENES / FCM_SCENES pick subsets. Idempotent (rerun to resume: complete runs are skipped, interrupted ones
# resume bitwise from their checkpoints). Then: python configs/paper/paper_size_report.py DIR docs/reproduction.
set -eu
out=${1:-runs/paper_size}
here=$(dirname "$0")
mkdir -p "$out"
fast_scenes=${SCENES:-"phi_2.2 phi_0.4 phi_0.8 phi_1.6 phi_5 phi_10 phi_15 case_i_passive_2.2 case_ii_noflow_2.2 steady_beta_0.12_2.2 chlamy_beta_0.12_2.2 chlamy_beta_0.5_2.2"}
fcm_scenes=${FCM_SCENES:-"phi_0 phi_2.2 phi_10"}
for seeds in 1 ${SEEDS:-3}; do
    workers=${WORKERS:-$([ "$seeds" = 1 ] && echo 1 || echo 2)}
    par="--workers $workers"
    [ -n "${THREADS:-}" ] && par="$par --threads $THREADS"
    for s in $fast_scenes; do
        squirmsim sweep "$here/$s.toml" --seeds "$seeds" -o "$out/fast_$s" $par --set 'solver.method="fast"' || true
    done
    for s in $fcm_scenes; do
        squirmsim sweep "$here/$s.toml" --seeds "$seeds" -o "$out/fcm_$s" $par || true
    done
done
