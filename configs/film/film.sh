#!/bin/sh
# The film study (issue 23; docs/film.md): squirmers and Brownian tracers between
# stress-free walls, the paper's parameters, one `squirmsim sweep` per film height:
#
#   nice -n 19 sh configs/film/film.sh runs/film                  # every stage
#   STAGES="passive 15" nice -n 19 sh configs/film/film.sh runs/film
#
# Idempotent (rerun the same command to resume: complete runs are skipped, interrupted
# ones resume bitwise from their checkpoints). SEEDS (3), WORKERS (1), THREADS override.
# Stages, cheapest and most telling first:
#   passive   tracers alone at Lz = 15, 20, 30, 60 um (Lx = 115) and Lz = 15 at Lx = 230:
#             D0 in the film plane against Lz and Lx/Lz
#   15 20 30 60   squirmers at phi_v = 2.2, 5, 10 % in a film of that height (Lx = Ly =
#             115 um), and 7 % at Lz = 15 (Kurtuldu's D_eff/D0 ~ 900 there), the fast
#             method (at 15 um its pair corrections add the images one period away:
#             docs/film.md)
#   fcm_20 fcm_15   the full model at Lz = 20 and 15 um, 5 %: the fast method's spot checks
#             in a film (at 15 um the one that needs the images)
# Measured cost of a step (2 threads, other runs beside it): fcm 0.46 s at Lz = 15 and 5 %,
# fast 0.046 s there and 0.107 s at Lz = 20 (`squirmsim validate`); the grid, hence the
# step, grows like Lz.
# Then: python configs/film/film_report.py runs/film docs/film (in-plane D_eff/D0 per
# film height, power laws, kurtosis), or squirmsim analyze on a folder's files.
set -eu
out=${1:-runs/film}
here=$(dirname "$0")
mkdir -p "$out"
stages=${STAGES:-"passive 15 20 30 60 fcm_20 fcm_15"}
par="--workers ${WORKERS:-1}"
[ -n "${THREADS:-}" ] && par="$par --threads $THREADS"
seeds=${SEEDS:-3}
for stage in $stages; do
    case $stage in
    passive)
        for lz in 15.0 20.0 30.0 60.0; do
            squirmsim sweep "$here/passive.toml" --seeds "$seeds" -o "$out/passive_$lz" $par \
                --set "domain.box=[115.0, 115.0, $lz]" || true
        done
        squirmsim sweep "$here/passive.toml" --seeds "$seeds" -o "$out/passive_15.0_wide" $par \
            --set "domain.box=[230.0, 230.0, 15.0]" || true ;;
    15)
        squirmsim sweep "$here/film.toml" --seeds "$seeds" -o "$out/film_15.0" $par \
            --set 'solver.method="fast"' \
            --vary species.squirmer.volume_fraction=0.022,0.05,0.07,0.10 || true ;;
    20 | 30 | 60)
        squirmsim sweep "$here/film.toml" --seeds "$seeds" -o "$out/film_$stage.0" $par \
            --set "domain.box=[115.0, 115.0, $stage.0]" --set 'solver.method="fast"' \
            --vary species.squirmer.volume_fraction=0.022,0.05,0.10 || true ;;
    fcm_20)
        squirmsim sweep "$here/film.toml" --seeds 1 -o "$out/fcm_20.0" $par \
            --set "domain.box=[115.0, 115.0, 20.0]" || true ;;
    fcm_15)
        squirmsim sweep "$here/film.toml" --seeds 1 -o "$out/fcm_15.0" $par || true ;;
    *)
        echo "film.sh: unknown stage $stage" >&2
        exit 2 ;;
    esac
done
