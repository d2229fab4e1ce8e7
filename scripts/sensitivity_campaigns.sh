#!/usr/bin/env bash
# The campaigns behind the sensitivity report (issue 4): one-at-a-time sweeps around the baseline (the
# paper's Fig. 9) and the FE-direct Saltelli design, then the report. Resumable like every campaign.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
TM=".venv/bin/targetmotion"
export TARGETMOTION_HOME=${TARGETMOTION_HOME:-runs}  # the repository's results land in the committed tree
"$TM" campaign run --design oat --n 5 --name oat_cube_full --executor process --workers 2
"$TM" sobol --model fe --n 64 --seed 0 --executor process --workers 2
"$TM" report sensitivity
