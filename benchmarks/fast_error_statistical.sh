#!/bin/sh
# Error report (b): fcm vs fast, half-box 2.2 % and 10 % scenes, seeds 1-3, 1 s each.
#   PYTHONPATH=. nice -n 5 sh benchmarks/fast_error_statistical.sh runs/fast_stat
# then: PYTHONPATH=. python benchmarks/fast_error_compare.py runs/fast_stat
# Half box as configs/paper/sweep.sh REDUCED=1 (L = 57.5, grid 96 for fcm, 157 tracers).
set -eu
out=${1:-runs/fast_stat}
mkdir -p "$out"
SEEDS=${SEEDS:-"1 2 3"}
SCENES=${SCENES:-"phi_2.2 phi_10"}
common="--set domain.box=57.5 --set domain.grid=96 --set species.tracer.count=157 --set time.duration=1.0 --set solver.threads=2 --set time.dt=1e-3 --set output.every=10"
# seed-major for each method, so that a cut-short sweep still has every scene
for method in ${METHODS:-fast fcm}; do
  for seed in $SEEDS; do
    for s in $SCENES; do
      f="$out/${s}_${method}_s$seed.h5"
      [ -f "$f" ] && [ ! -f "$f.ckpt" ] && continue
      echo "$(date -u +%T) run $f"
      python -m squirmsim.cli run "configs/paper/$s.toml" -o "$f" $common --set time.seed=$seed \
          --set "solver.method=\"$method\"" --overwrite
    done
  done
done
echo "$(date -u +%T) done"
