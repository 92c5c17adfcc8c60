#!/usr/bin/env bash
# Render the textured synthetic splits of the bundled model (configs/synth-ycbv-splits.txt lists each one's
# seed, focal jitter, size, unannotated distractor models, camera, places behind others and camera elevation)
# with `tinypose synth`, so the whole recipe's data comes from one list.
#
# Usage: scripts/render_synth_ycbv.sh [SPLIT ...]   every split of the list when none is named
# Settings from the environment [defaults]:
#   YCB_MODELS   the YCB textured scans, one folder per object (e.g. 025_mug/textured.obj), or BOP's
#                ycbv_models/models [required]
#   DATA         dataset folder the splits are written into [data/synth-ycbv-tex]
#   WORKERS      render processes [2]
#   TINYPOSE     the command-line tool [tinypose]
set -euo pipefail

cd "$(dirname "$0")/.."
LIST=configs/synth-ycbv-splits.txt
: "${YCB_MODELS:?set YCB_MODELS to the folder of the YCB textured scans}"
DATA=${DATA:-data/synth-ycbv-tex}
WORKERS=${WORKERS:-2}
TINYPOSE=${TINYPOSE:-tinypose}

wanted=("$@")
known=$(grep -v '^#' "$LIST" | awk 'NF {print $1}')
for name in "${wanted[@]}"; do
    if ! grep -qx "$name" <<<"$known"; then
        echo "render_synth_ycbv: no split '$name' in $LIST" >&2
        exit 2
    fi
done

grep -v '^#' "$LIST" | while read -r split seed jitter scenes distractors camera behind elevation; do
    [ -n "$split" ] || continue
    if [ "${#wanted[@]}" -gt 0 ] && ! printf '%s\n' "${wanted[@]}" | grep -qx "$split"; then
        continue
    fi
    echo "render_synth_ycbv: $split (seed $seed, camera $camera, focal jitter $jitter, $scenes scenes," \
        "up to $distractors distractor models, behind $behind, elevation $elevation)"
    $TINYPOSE synth --out "$DATA" --models "$YCB_MODELS" --objects ycbv:2,4,5,12,14,15 --workers "$WORKERS" \
        --objects-per-image 3,5 --scenes "$scenes" --images-per-scene 100 --seed "$seed" \
        --camera "$camera" --camera-jitter "$jitter" --model-distractors "$distractors" --behind "$behind" \
        --camera-elevation "$elevation" --split "$split" </dev/null
done
