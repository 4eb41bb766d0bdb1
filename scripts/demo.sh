#!/usr/bin/env bash
# The main job: the stability reports of the paper's four cases.
set -euo pipefail
for case in paper_sim_stable paper_sim_unstable paper_rig_stable paper_rig_unstable; do
    echo "=================== ${case} ==================="
    stability_report --params-file "config/${case}.yaml"
    echo
done
