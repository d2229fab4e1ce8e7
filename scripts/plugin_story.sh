#!/usr/bin/env bash
# The plug-in story: a measurement file whose gel stiffens with depth -> compare -> diagnose ("none of the
# library explains it") -> the effect written as a plug-in and installed -> diagnose (the plug-in's effect
# first) -> apply -> compare (the error falls) -> the MLflow experiment shows it.
#
#   bash scripts/plugin_story.sh [OUT]       (default OUT=runs/plugin_story; run from the checkout)
#
# The plug-in is examples/plugins/graded_gel, installed with pip into OUT/plugins and put on PYTHONPATH
# (`pip install -e examples/plugins/graded_gel` into the environment does the same). The truth
# (validation.synthetic, seed 1): the FE model on a finer mesh with a graded gel, E(d) = E0 (1 + 0.03 d)
# hidden, the phantom's uncertain parameters perturbed, three repeats; the file holds only the measurements.
set -euo pipefail
OUT=${1:-runs/plugin_story}
PY=${PY:-python}
TM=${TM:-targetmotion}
mkdir -p "$OUT"
export TARGETMOTION_HOME=${TARGETMOTION_HOME:-runs}
export MLFLOW_TRACKING_URI=${MLFLOW_TRACKING_URI:-sqlite:///$OUT/mlflow.db}
CACHE=${CACHE:-runs/cache/plugin_diagnose}  # FE runs of compare and diagnose
TRUTH=${TRUTH:-runs/cache/plugin_truth}      # the truth's FE runs
SITE="$OUT/plugins"

# The lab's file (made here with the effect hidden; a lab would bring its own).
"$PY" -m pip install -q --no-deps --no-build-isolation --target "$OUT/build-site" examples/plugins/graded_gel
PYTHONPATH="$OUT/build-site" "$PY" -m validation.synthetic --hidden graded_gel:gradient_per_mm=0.03 --seed 1 \
    --cache "$TRUTH" --out "$OUT/measurements.csv"
rm -rf "$OUT/build-site"

echo "== version 0: the paper's model"
"$TM" compare --measurements "$OUT/measurements.csv" --model fe --cache "$CACHE" --out "$OUT/v0" --experiment plugin_story
echo "== diagnose, the built-in library"
"$TM" diagnose --measurements "$OUT/measurements.csv" --cache "$CACHE" --experiment plugin_story || true
echo "== the plug-in installed"
"$PY" -m pip install -q --no-deps --no-build-isolation --target "$SITE" examples/plugins/graded_gel
export PYTHONPATH="$SITE${PYTHONPATH:+:$PYTHONPATH}"
"$TM" effects | grep -A4 '^graded_gel'
echo "== diagnose again"
"$TM" diagnose --measurements "$OUT/measurements.csv" --cache "$CACHE" --apply "$OUT/fixed.json" --experiment plugin_story
echo "== version 1: with the diagnosed effect"
"$TM" compare --measurements "$OUT/measurements.csv" --config "$OUT/fixed.json" --model fe --cache "$CACHE" \
    --out "$OUT/v1" --step 1 --experiment plugin_story
echo "reports: $OUT/v0/index.html, $OUT/v1/index.html; error by version: $OUT/v1/error_by_version.png"
echo "MLflow: mlflow ui --backend-store-uri $MLFLOW_TRACKING_URI  (experiment 'plugin_story')"
