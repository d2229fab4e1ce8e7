#!/usr/bin/env bash
# The end-to-end story: a measurement file with a hidden skin rupture -> compare (the deep indentations
# fail) -> diagnose (rupture first) -> apply -> compare (the error falls) -> the MLflow experiment shows it.
#
#   bash scripts/rupture_story.sh [OUT]        (default OUT=runs/story; `make story` runs it in the venv)
#
# The truth (validation.synthetic, seed 5): the FE model on a finer mesh (refinement 1.5) with the
# phantom's uncertain parameters perturbed and a rupture at 0.45 N hidden; n = 3 repeats with tracking
# noise and indentor jitter; 4 phantoms x 6 depths = 24 conditions. The file holds only the measurements.
set -euo pipefail
OUT=${1:-runs/story}
PY=${PY:-python}
TM=${TM:-targetmotion}
mkdir -p "$OUT"
export TARGETMOTION_HOME=${TARGETMOTION_HOME:-runs}  # the repository's results land in the committed tree
export MLFLOW_TRACKING_URI=${MLFLOW_TRACKING_URI:-sqlite:///$OUT/mlflow.db}
CACHE=${CACHE:-runs/cache/diagnose}  # FE runs of compare and diagnose (the truth's go to runs/cache/truth)

"$PY" -m validation.synthetic --hidden rupture:threshold_n=0.45,residual_fraction=0.5 --seed 5 --out "$OUT/measurements.csv"
echo "== version 0: the paper's model"
"$TM" compare --measurements "$OUT/measurements.csv" --model fe --cache "$CACHE" --out "$OUT/v0" --experiment story
echo "== diagnose"
"$TM" diagnose --measurements "$OUT/measurements.csv" --cache "$CACHE" --apply "$OUT/fixed.json" --experiment story
echo "== version 1: with the diagnosed effect"
"$TM" compare --measurements "$OUT/measurements.csv" --config "$OUT/fixed.json" --model fe --cache "$CACHE" \
    --out "$OUT/v1" --step 1 --experiment story
echo "reports: $OUT/v0/index.html, $OUT/v1/index.html; error by version: $OUT/v1/error_by_version.png"
echo "MLflow: mlflow ui --backend-store-uri $MLFLOW_TRACKING_URI  (experiment 'story')"
