#!/bin/sh
# Run the paper's scenes and analyse them. Plain shell; each run is resumable.
#
#   sh configs/paper/sweep.sh runs/paper                 # the paper's sizes (about an hour per scene per 2 cores)
#   REDUCED=1 sh configs/paper/sweep.sh runs/reduced     # half the box edge (L = 57.5 um, 96^3, 157 tracers)
#
# SCENES (space-separated stems of configs/paper/*.toml) picks a subset; DURATION (s)
# overrides each scene's duration; THREADS sets solver.threads.
set -eu
out=${1:-runs/paper}
here=$(dirname "$0")
mkdir -p "$out"
scenes=${SCENES:-"phi_0 phi_0.4 phi_0.8 phi_1.6 phi_2.2 phi_5 phi_10 phi_15 case_i_passive_2.2 case_ii_noflow_2.2 steady_beta_0.12_2.2 chlamy_beta_0.12_2.2 chlamy_beta_0.5_2.2"}
extra=""
if [ "${REDUCED:-0}" = 1 ]; then
    # same grid spacing, volume fractions and tracer density in a box of half the edge
    extra="--set domain.box=57.5 --set domain.grid=96 --set species.tracer.count=157"
fi
[ -n "${DURATION:-}" ] && extra="$extra --set time.duration=$DURATION"
[ -n "${THREADS:-}" ] && extra="$extra --set solver.threads=$THREADS"
for s in $scenes; do
    traj="$out/$s.h5"
    if [ -f "$traj.ckpt" ]; then
        squirmsim run "$here/$s.toml" -o "$traj" $extra --resume
    elif [ ! -f "$traj" ]; then
        squirmsim run "$here/$s.toml" -o "$traj" $extra
    fi
done
# the analyses of the paper's figures
squirmsim analyze all "$out/phi_2.2.h5" --lags 0.06,0.12,0.3 -o "$out/analysis/phi_2.2" || true
for s in $scenes; do
    [ -f "$out/$s.h5" ] && squirmsim analyze all "$out/$s.h5" --lags 0.12,0.3 -o "$out/analysis/$s" || true
done
ls "$out"/phi_*.h5 >/dev/null 2>&1 && squirmsim analyze sweep "$out"/phi_*.h5 -o "$out/analysis/sweep" || true
