#!/bin/sh
# The paper scene's step before and after a change, alternated in one session:
#     sh benchmarks/ab_speed.sh [REV] > benchmarks/results/NAME.txt
# REV (default HEAD) is unpacked with `git archive` into a temporary folder; each round
# runs benchmarks/paper_steps.py (full model) and benchmarks/fast_speed.py (fast method)
# on phi_2.2 there and in this working tree, twice, so both see the same machine load.
# FAST_ARGS are added to fast_speed.py's (e.g. "--tracers 12550 --skip-fcm"); FCM=0 skips
# the full model's steps; SCENE (default phi_2.2) picks the configs/paper scene.
set -eu
rev=${1:-HEAD}
repo=$(cd "$(dirname "$0")/.." && pwd)
base=$(mktemp -d)
trap 'rm -rf "$base"' EXIT
git -C "$repo" archive "$rev" | tar -x -C "$base"
echo "# before: $rev ($(git -C "$repo" rev-parse --short "$rev")), after: the working tree; $(date -u)"
for round in 1 2; do
    for which in before after; do
        if [ "$which" = before ]; then dir=$base; else dir=$repo; fi
        echo "=== round $round: $which ($(date -u +%H:%M:%S))"
        if [ "${FCM:-1}" != 0 ]; then
            (cd "$dir" && PYTHONPATH="$dir" python benchmarks/paper_steps.py --steps 10 --scenes "${SCENE:-phi_2.2}" 2>&1 | tail -4)
        fi
        # shellcheck disable=SC2086 # FAST_ARGS: words
        (cd "$dir" && PYTHONPATH="$dir" python benchmarks/fast_speed.py "configs/paper/${SCENE:-phi_2.2}.toml" --repeat 5 ${FAST_ARGS:-} 2>&1 |
            grep -E "step / 9 FFTs|fcm step / fast step|median")
    done
done
