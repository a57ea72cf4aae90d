#!/usr/bin/env bash
# The real-frame validation report: every refinement preset with the default abstraction on real frames (texture),
# the learned abstraction (rgb, rgbd), the depth-only baseline and the oracle abstraction (a diagnostic) on real
# YCB-Video video 0000 (../shared/ycbv_real, frames 000001-000020), init perturbed:15,0.02,
# then scripts/real_frames_report.py (refined - init AUC with the acceptance check on and off, objects closer /
# farther, pictures). Video 0000 is the validation video: videos 0001-0002 are for training.
#
#   LP_NUM_THREADS=1 OMP_NUM_THREADS=1 bash scripts/real_frames.sh [OUT] [EXTRA bench run ARGS for learned runs]
#   e.g.  bash scripts/real_frames.sh /tmp/rf --segmentation-checkpoint ckpt/segmentation_net.pt
#
# OUT defaults to results/real_frames/val0000. The run folders go to $RUNS (default: a temporary folder,
# removed at the end); only the report and the pictures land in OUT. One run at a time, one worker each.
# Besides the presets: `rgb_no_check` (--no-accept-check, the same optimisation: its poses equal the check-on
# run's T_optimised) and `rgb_no_labels` (a copy of video 0000 without its -label.png files: every frame refines).
set -euo pipefail
REPO="$(cd "$(dirname "$0")/.." && pwd)"
OUT="${1:-$REPO/results/real_frames/val0000}"
shift || true
EXTRA=("$@")
SHARED="${ARC6D_SHARED:-$REPO/../shared}"
BENCH="${BENCH:-$REPO/.venv/bin/bench}"
PY="${PY:-$REPO/.venv/bin/python}"
export LP_NUM_THREADS="${LP_NUM_THREADS:-1}" OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}"
for need in "$SHARED/ycbv_real/data/0000" "$SHARED/ycbv_real/image_sets/classes.txt" "$SHARED/ycbv/models"; do
  [ -e "$need" ] || { echo "real_frames.sh: $need: not found (set ARC6D_SHARED)" >&2; exit 2; }
done
TMP="$(mktemp -d)"
trap 'rm -rf "$TMP"' EXIT
RUNS="${RUNS:-$TMP/runs}"

# the validation root: video 0000 only; and a copy of it without label images
ROOT="$TMP/val0000"
NOLABEL="$TMP/val0000_no_labels"
for r in "$ROOT" "$NOLABEL"; do
  mkdir -p "$r/image_sets"
  ln -s "$(cd "$SHARED/ycbv/models" && pwd)" "$r/models"
  cp "$SHARED/ycbv_real/image_sets/classes.txt" "$r/image_sets/"
  grep '^0000/' "$SHARED/ycbv_real/image_sets/keyframe.txt" > "$r/image_sets/keyframe.txt"
done
ln -s "$(cd "$SHARED/ycbv_real/data" && pwd)" "$ROOT/data"
mkdir -p "$NOLABEL/data/0000"
for f in "$SHARED"/ycbv_real/data/0000/*-{color.png,depth.png,meta.mat}; do
  ln -s "$(cd "$(dirname "$f")" && pwd)/$(basename "$f")" "$NOLABEL/data/0000/"
done

run() {  # NAME DATA_ROOT ARGS...
  local name="$1" root="$2"
  shift 2
  echo "== $name: bench run --data-root ROOT --init perturbed:15,0.02 $*" >&2
  "$BENCH" run --data-root "$root" --init perturbed:15,0.02 --workers 1 --no-progress --out "$RUNS/$name" "$@"
}
start=$(date +%s)
run rgb "$ROOT" --refine-preset rgb
run robust "$ROOT" --refine-preset robust
run ray-pyramid "$ROOT" --refine-preset ray-pyramid
run paper "$ROOT" --refine-preset paper
run ray-pyramid-depth "$ROOT" --refine-preset ray-pyramid-depth
run rgbd "$ROOT" --refine-preset rgbd
run learned_rgb "$ROOT" --abstraction learned --refine-preset rgb "${EXTRA[@]}"
run learned_rgbd "$ROOT" --abstraction learned --refine-preset rgbd "${EXTRA[@]}"
run depth_only "$ROOT" --abstraction none --depth-weight 1
run depth_only_ray-pyramid "$ROOT" --abstraction none --depth-weight 1 --refine-preset ray-pyramid
run oracle_rgb "$ROOT" --abstraction oracle --refine-preset rgb
run oracle_rgbd "$ROOT" --abstraction oracle --refine-preset rgbd
run rgb_no_check "$ROOT" --refine-preset rgb --no-accept-check
run rgb_no_labels "$NOLABEL" --refine-preset rgb
"$PY" "$REPO/scripts/real_frames_report.py" --out "$OUT" \
  "$RUNS"/{rgb,robust,ray-pyramid,paper,ray-pyramid-depth,rgbd,learned_rgb,learned_rgbd,depth_only,depth_only_ray-pyramid,oracle_rgb,oracle_rgbd,rgb_no_check,rgb_no_labels} \
  --pictures rgb rgbd learned_rgb depth_only oracle_rgbd --frames 0000/000001 0000/000011 \
  --same rgb_no_check=rgb:T_optimised rgb_no_labels=rgb:T_refined
echo "real_frames.sh: $(( $(date +%s) - start )) s wall; report in $OUT/summary.md; CPU (user, system: this shell, then its children):" >&2
times >&2
