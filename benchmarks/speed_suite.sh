#!/bin/sh
# Every speed figure of the README, in one go, on an otherwise idle machine:
#   PYTHONPATH=. sh benchmarks/speed_suite.sh benchmarks/results
# paper_steps: one process per scene (peak memory is per process); fast_speed: the fast
# method against the full model and the floor, at 2.2 %, 15 % and 2.2 % with 12 550 tracers;
# fast_kernels: where the fast step goes and its kernel choices.
set -eu
out=${1:-benchmarks/results}
scenes=${SCENES:-"phi_0 phi_0.4 phi_0.8 phi_1.6 phi_2.2 phi_5 phi_10 phi_15 case_i_passive_2.2 case_ii_noflow_2.2 steady_beta_0.12_2.2 chlamy_beta_0.12_2.2 chlamy_beta_0.5_2.2"}
f="$out/paper_steps_scenes.txt"
echo "# $(date -u) load $(cut -d' ' -f1-3 /proc/loadavg)" > "$f"
first=1
for s in $scenes; do
    if [ $first = 1 ]; then
        python benchmarks/paper_steps.py --steps "${STEPS:-10}" --scenes "$s" >> "$f"
        first=0
    else
        python benchmarks/paper_steps.py --steps "${STEPS:-10}" --scenes "$s" | grep -v "^# python\|^# step_s\|^ *scene " >> "$f"
    fi
done
echo "# load after $(cut -d' ' -f1-3 /proc/loadavg)" >> "$f"
for args in "configs/paper/phi_2.2.toml --repeat 7:phi_2.2" "configs/paper/phi_15.toml --repeat 3:phi_15" \
            "configs/paper/phi_2.2.toml --tracers 12550 --repeat 3:phi_2.2_12550"; do
    a=${args%%:*}; tag=${args##*:}
    { echo "# PYTHONPATH=. python benchmarks/fast_speed.py $a   ($(date -u); load $(cut -d' ' -f1-3 /proc/loadavg))";
      python benchmarks/fast_speed.py $a; echo "# load after: $(cut -d' ' -f1-3 /proc/loadavg)"; } > "$out/fast_speed_$tag.txt"
done
{ echo "# PYTHONPATH=. python benchmarks/fast_kernels.py   ($(date -u); load $(cut -d' ' -f1-3 /proc/loadavg))";
  python benchmarks/fast_kernels.py; } > "$out/fast_kernels.txt"
