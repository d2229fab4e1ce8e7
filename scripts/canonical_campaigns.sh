#!/usr/bin/env bash
# The canonical FE datasets (issue 4), in priority order. Resumable: rerun it and each campaign continues
# where it stopped (stored runs are skipped). Training designs are scrambled Sobol'; the test designs are
# maximin LHS with independent seeds, never used for training or tuning.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
TM=".venv/bin/targetmotion"
export TARGETMOTION_HOME=${TARGETMOTION_HOME:-runs}  # the repository's results land in the committed tree
run() { "$TM" campaign run --executor process --workers 2 "$@"; }
run --design sobol --n 1024 --seed 1   --geometry cube       --support full    --name train_cube_full
run --design lhs   --n 256  --seed 101 --geometry cube       --support full    --name test_cube_full
run --design sobol --n 512  --seed 2   --geometry cube       --support partial --name train_cube_partial
run --design lhs   --n 64   --seed 102 --geometry cube       --support partial --name test_cube_partial
run --design sobol --n 512  --seed 3   --geometry hemisphere --support full    --name train_hemisphere
run --design lhs   --n 64   --seed 103 --geometry hemisphere --support full    --name test_hemisphere
# The planner aims the needle to the far side of the target when the support is asymmetric: the cases
# whose lateral motion is not odd in the offset also need negative offsets (their Table I range is 0-5 mm).
run --design sobol --n 256 --seed 4   --geometry cube       --support partial --range offset_mm=-5:0 --name train_cube_partial_neg
run --design sobol --n 128 --seed 5   --geometry hemisphere --support full    --range offset_mm=-3:0 --name train_hemisphere_neg
