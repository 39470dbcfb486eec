#!/usr/bin/env bash
# The downstream study at lerobot's ACT defaults on one GPU, sized to finish in about 12 minutes on one
# H100 with 16 CPU cores: a 100-episode transfer build at 96x128 (CPU), the eval's curation scores,
# three policies trained at once on the GPU, each evaluated on the same 100 held-out attempts (the
# environments on the CPU cores, lerobot-eval's async vector env), with a learning curve of three
# checkpoints and the final policy on 20 attempts each.
#
#   bash tests/benchmarks/downstream_gpu.sh [OUT]          # OUT defaults to $OUT or /tmp/downstream_gpu
#
# Knobs (environment): TASK (transfer), EPISODES (100), IMAGE_SIZE (96x128), STEPS (unset: sized from a
# profile of one step, see below), TRAIN_BUDGET_S (360), BATCH (8), EVAL_EPISODES (100), EVAL_BATCH (5),
# CURVE_EPISODES (20), JOBS (3), DEVICE (cuda), ROOT (a dataset to use instead of building one),
# PYTHON (.venv/bin/python).
#
# lerobot's ACT defaults: dim_model 512, 8 heads, ffn 3200, 4 encoder / 1 decoder / 4 VAE layers,
# chunk 100, lr 1e-5, batch 8, the ImageNet ResNet-18 when torchvision's file is in $TORCH_HOME (the
# device machine reaches no network; without the file the backbone starts from scratch, said below).
# Not yet run on a GPU: the sizing is from the CPU profile (tests/benchmarks/RESULTS.md, 2026-12-17,
# issue 28) and from the profile this script runs first.
set -euo pipefail
cd "$(dirname "$0")/../.."
PYTHON=${PYTHON:-.venv/bin/python}
BIN=$(dirname "$PYTHON")
OUT_DIR=${1:-${OUT:-/tmp/downstream_gpu}}
TASK=${TASK:-transfer}
EPISODES=${EPISODES:-100}
IMAGE_SIZE=${IMAGE_SIZE:-96x128}
BATCH=${BATCH:-8}
EVAL_EPISODES=${EVAL_EPISODES:-100}
JOBS=${JOBS:-3}
EVAL_BATCH=${EVAL_BATCH:-5}
CURVE_EPISODES=${CURVE_EPISODES:-20}
DEVICE=${DEVICE:-cuda}
TRAIN_BUDGET_S=${TRAIN_BUDGET_S:-360}
ROOT=${ROOT:-$OUT_DIR/${TASK}_${IMAGE_SIZE}}
export HF_HUB_OFFLINE=1 WANDB_MODE=disabled PYTHONPATH=$PWD LP_NUM_THREADS=1 OMP_NUM_THREADS=2
mkdir -p "$OUT_DIR"
START=$(date +%s)
stamp() { echo "[$(( $(date +%s) - START )) s] $*"; }

nvidia-smi --query-gpu=name,memory.total --format=csv,noheader || true
if [ ! -f "$ROOT/meta/info.json" ]; then
  stamp "building $EPISODES $TASK episodes at $IMAGE_SIZE"
  "$BIN/silentfail" build --task "$TASK" --episodes "$EPISODES" --image-size "$IMAGE_SIZE" --root "$ROOT" \
    > "$OUT_DIR/build.log" 2>&1
fi

WEIGHTS=ResNet18_Weights.IMAGENET1K_V1
if ! ls "${TORCH_HOME:-$HOME/.cache/torch}"/hub/checkpoints/resnet18-*.pth > /dev/null 2>&1; then
  echo "no ImageNet ResNet-18 in ${TORCH_HOME:-$HOME/.cache/torch}/hub/checkpoints: backbone from scratch"
  WEIGHTS=
fi

if [ -z "${STEPS:-}" ]; then
  # One step at the defaults, data loading in the main process (lerobot-train's loader with workers
  # is faster, so this errs towards fewer steps). Three trainings share the GPU: budget 1.5x per step.
  stamp "profiling one training step"
  "$PYTHON" tests/benchmarks/profile_act_step.py --root "$ROOT" --device "$DEVICE" --threads 2 --steps 20 \
    --warmup 5 --batch-size "$BATCH" --backbone-weights "$WEIGHTS" --out "$OUT_DIR/profile.json" \
    | tee "$OUT_DIR/profile.md"
  STEPS=$("$PYTHON" -c "import json,sys; s=json.load(open(sys.argv[1]))['median_s']['step_wall']; \
print(max(1000, int($TRAIN_BUDGET_S / (1.5 * s)) // 1000 * 1000))" "$OUT_DIR/profile.json")
fi
stamp "training $JOBS policies for $STEPS steps at once"

# downstream.py leaves lerobot's default (the ImageNet weights, downloaded) on a GPU: say which.
POLICY_ARGS=("--policy-arg=--policy.pretrained_backbone_weights=${WEIGHTS:-null}")
"$PYTHON" tests/benchmarks/downstream.py --root "$ROOT" --out "$OUT_DIR/study" --steps "$STEPS" \
  --batch-size "$BATCH" --num-workers 4 --device "$DEVICE" --threads 2 --jobs "$JOBS" \
  --eval-episodes "$EVAL_EPISODES" --eval-batch-size "$EVAL_BATCH" --curve-every $(( STEPS / 4 )) \
  --curve-episodes "$CURVE_EPISODES" \
  "${POLICY_ARGS[@]}" | tee "$OUT_DIR/downstream.out"
stamp "done"
