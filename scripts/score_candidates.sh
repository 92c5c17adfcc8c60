#!/usr/bin/env bash
# Score a fine-tuning run's candidates on the validation splits, side by side with the engine they would
# replace: the run's end (the EMA weights of last.pt), its end averaged half and half with the checkpoint it
# started from (`tinypose average`), and the baseline engine. Each is exported with float16 weights like the
# bundled engine and scored with `tinypose eval` on val_synt (the served answer, the threshold calibration
# and the paired bootstrap against the baseline), val_synt_wide and val_synt_occ (the served answer and the
# error budget per visibility stratum); the table at the end is what a selection rule is applied to.
#
# Usage, from the repository root: scripts/score_candidates.sh RUN_DIR START.pt BASELINE.onnx
#   RUN_DIR        a run folder with last.pt (runs/NAME)
#   START.pt       the checkpoint the run started from (its init.path)
#   BASELINE.onnx  the engine to compare with, e.g. model/weights/tinydetr_pose_synth_ycbv.onnx
# Settings from the environment [defaults]:
#   YCB_MODELS   the YCB textured scans (as for scripts/render_synth_ycbv.sh) [required]
#   DATA         dataset folder with the validation splits [data/synth-ycbv-tex]
#   OUT          where the engines and the JSON go [RUN_DIR/candidates]
#   TINYPOSE     the command-line tool [tinypose]
#   PYTHON       the interpreter that prints the table [python]
set -euo pipefail

if [ "$#" -ne 3 ]; then
    echo "usage: scripts/score_candidates.sh RUN_DIR START.pt BASELINE.onnx" >&2
    exit 2
fi
run=$1 start=$2 baseline=$3
: "${YCB_MODELS:?set YCB_MODELS to the folder of the YCB textured scans}"
DATA=${DATA:-data/synth-ycbv-tex}
OUT=${OUT:-$run/candidates}
TINYPOSE=${TINYPOSE:-tinypose}
PYTHON=${PYTHON:-python}
for file in "$run/last.pt" "$start" "$baseline"; do
    if [ ! -f "$file" ]; then
        echo "score_candidates: no file $file" >&2
        exit 2
    fi
done
for split in val_synt val_synt_wide val_synt_occ; do
    if [ ! -d "$DATA/$split" ]; then
        echo "score_candidates: no split $DATA/$split (render it: scripts/render_synth_ycbv.sh $split)" >&2
        exit 2
    fi
done

mkdir -p "$OUT"
# The end's engine is exported from end.pt as written (float16 storage), the checkpoint a bundle is exported
# from, so the engine scored here is the one that would ship.
$TINYPOSE export --weights "$run/last.pt" --ema --output "$OUT/end.onnx" --fp16-weights \
    --save-inference-checkpoint "$OUT/end.pt"
$TINYPOSE average "$start" "$OUT/end.pt" --output "$OUT/avg.pt"
$TINYPOSE export --weights "$OUT/avg.pt" --output "$OUT/avg.onnx" --fp16-weights
cp "$baseline" "$OUT/baseline.onnx"

# score CANDIDATE SPLIT [EVAL FLAGS ...]: OUT/CANDIDATE.onnx on SPLIT, into OUT/CANDIDATE.SPLIT.json (and .txt)
score() {
    local candidate=$1 split=$2
    shift 2
    $TINYPOSE eval --onnx "$OUT/$candidate.onnx" --data "$DATA" --split "$split" --models "$YCB_MODELS" --no-bop \
        "$@" --json "$OUT/$candidate.$split.json" >"$OUT/$candidate.$split.txt"
}

for candidate in end avg baseline; do
    against=(--baseline "$baseline")
    if [ "$candidate" = baseline ]; then
        against=()
    fi
    echo "score_candidates: $candidate"
    score "$candidate" val_synt --served --calibrate "${against[@]}"
    score "$candidate" val_synt_wide
    score "$candidate" val_synt_occ --served --error-budget
done
$PYTHON -m training.evaluation.candidates "$OUT"
