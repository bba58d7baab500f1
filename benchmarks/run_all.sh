#!/bin/sh
# Run every benchmark once, one after the other, with the settings of the committed
# results, and write benchmarks/results/<benchmark>.json for each (--save).
#
#   sh benchmarks/run_all.sh            # all (about 30-40 min on a loaded 2-core machine)
#   sh benchmarks/run_all.sh ssim_matrix ei_size    # some
#
# Needs ../shared/data (or $AAM_SHARED_DATA); fit_vs_menpofit creates its own venv on
# first use (PyPI).  demo_evaluate runs last: it measures the whole pipeline at the
# current commit.  Progress goes to stderr; the JSON to benchmarks/results/.
set -e
cd "$(dirname "$0")/.."
PY=${PYTHON:-.venv/bin/python}

run() {
    name=$1; shift
    if [ -n "$ONLY" ] && ! echo " $ONLY " | grep -q " $name "; then return 0; fi
    echo "== $name: $PY benchmarks/$name.py $*" >&2
    "$PY" "benchmarks/$name.py" "$@" --save > /dev/null
}

ONLY="$*"
run fit_vs_menpofit --frames 20 --json
run fit_speed --json
run fit_settings --json
run ssim_matrix --sizes 48 32 64 --threads 1 2 --json
run ei_size --json
run aamcore_claims --json
run blas_limiter --json
run transfer_measures --json
run video_access
run gui_latency
run long_clip
run annotation_effort --json
run demo_evaluate --json
# The same with one BLAS thread (the streaming transfer does not limit BLAS itself).
if [ -z "$ONLY" ] || echo " $ONLY " | grep -q " demo_evaluate_blas1 "; then
    echo "== demo_evaluate_blas1: OPENBLAS_NUM_THREADS=1 $PY benchmarks/demo_evaluate.py --variant blas1" >&2
    OPENBLAS_NUM_THREADS=1 "$PY" benchmarks/demo_evaluate.py --variant blas1 --save > /dev/null
fi
