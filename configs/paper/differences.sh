#!/bin/sh
# The measurements behind docs/reproduction.md's "differences" (issue 21): box size, long
# runs, barrier sensitivity. Each stage is one `squirmsim sweep`, idempotent (rerun the
# same command to resume; complete runs are skipped):
#
#   nice -n 19 sh configs/paper/differences.sh runs/differences            # every stage
#   STAGES="long_2.2 box230_2.2" nice -n 19 sh configs/paper/differences.sh runs/differences
#
# then: python configs/paper/differences_report.py runs/differences docs/reproduction
#
# Stages, cheapest and most telling first (the fast method throughout, as the paper-size
# study; SEEDS overrides the seed count of every stage, WORKERS/THREADS the parallelism):
#   long_2.2     2.2 %, L = 115 um, 20 s, 3 seeds      (lags to 10 s; burn-in, halves, drift)
#   box230_2.2   2.2 %, L = 230 um (512 squirmers, 10 040 tracers), 4 s, 3 seeds
#   long_10      10 %, L = 115 um, 20 s, 2 seeds
#   barrier_10   10 %, L = 115 um, 2 s (BARRIER_DURATION), 1 seed each, the same seed: range
#                1.05, 1.1, 1.2; strength x0.25, x0.5, x2, x4 of "auto" (37.70 pN here:
#                4 * 6 pi eta a_sw U); per-pair scaling. Same initial state and noise: the
#                differences are the barrier's, not the seeds'.
#   box230_10    10 %, L = 230 um (2 320 squirmers, 10 040 tracers), 2 s, 1 seed
#   box230_5     5 %, L = 230 um (~1 160 squirmers), 2 s, 1 seed   (D_eff(phi_v) at L = 230 um)
#   box230_15    15 %, L = 230 um (~3 490 squirmers), 2 s, 1 seed
#   fcm_15       15 %, L = 115 um, 4 s, 1 seed, the full model (192^3): the spot check at 15 %
#   barrier_2.2  2.2 %, L = 115 um, 4 s, 1 seed: range 1.1 and 1.2 (the largest effect at 10 %)
set -eu
out=${1:-runs/differences}
here=$(dirname "$0")
mkdir -p "$out"
stages=${STAGES:-"long_2.2 box230_2.2 barrier_10 long_10 fcm_15 box230_10"}
par="--workers ${WORKERS:-1}"
[ -n "${THREADS:-}" ] && par="$par --threads $THREADS"
fast='solver.method="fast"'
# 8x the volume at the same volume fraction and tracer density (1255 * 8)
big="--set domain.box=230.0 --set domain.grid=384 --set species.tracer.count=10040"
for stage in $stages; do
    case $stage in
    long_2.2)
        squirmsim sweep "$here/phi_2.2.toml" --seeds "${SEEDS:-3}" -o "$out/long_2.2" $par \
            --set "$fast" --set time.duration=20.0 || true ;;
    box230_2.2)
        squirmsim sweep "$here/phi_2.2.toml" --seeds "${SEEDS:-3}" -o "$out/box230_2.2" $par \
            --set "$fast" $big || true ;;
    long_10)
        squirmsim sweep "$here/phi_10.toml" --seeds "${SEEDS:-2}" -o "$out/long_10" $par \
            --set "$fast" --set time.duration=20.0 || true ;;
    barrier_10)
        bd="--set time.duration=${BARRIER_DURATION:-2.0}"
        squirmsim sweep "$here/phi_10.toml" --seeds "${SEEDS:-1}" -o "$out/barrier_range_10" $par \
            --set "$fast" $bd --vary steric.range=1.05,1.1,1.2 || true
        squirmsim sweep "$here/phi_10.toml" --seeds "${SEEDS:-1}" -o "$out/barrier_strength_10" $par \
            --set "$fast" $bd --vary steric.strength=9.425,18.85,75.40,150.8 || true
        squirmsim sweep "$here/phi_10.toml" --seeds "${SEEDS:-1}" -o "$out/barrier_scaling_10" $par \
            --set "$fast" $bd --set 'steric.scaling="pair"' || true ;;
    box230_10 | box230_5 | box230_15)
        squirmsim sweep "$here/phi_${stage#box230_}.toml" --seeds "${SEEDS:-1}" -o "$out/$stage" $par \
            --set "$fast" $big --set time.duration=2.0 || true ;;
    barrier_2.2)
        squirmsim sweep "$here/phi_2.2.toml" --seeds "${SEEDS:-1}" -o "$out/barrier_range_2.2" $par \
            --set "$fast" --vary steric.range=1.1,1.2 || true ;;
    fcm_15)
        squirmsim sweep "$here/phi_15.toml" --seeds "${SEEDS:-1}" -o "$out/fcm_15" $par || true ;;
    *)
        echo "differences.sh: unknown stage $stage" >&2
        exit 2 ;;
    esac
done
