#!/usr/bin/env bash
# The LeRobot worked example (docs/contact_policy.md): collect press demonstrations, export them as a
# LeRobotDataset, train LeRobot's Diffusion Policy on them with lerobot-train, and evaluate it through
# v2f's loop, judge and force cost from the expert's handover. Every figure goes to OUT as JSON.
#
#   scripts/lerobot_env.sh ~/.venvs/lerobot          # once: LeRobot 0.4.4 in its own environment
#   V2F_LEROBOT_PYTHON=~/.venvs/lerobot/bin/python scripts/lerobot_worked_example.sh OUT [STEPS]
#
# Sized for a 2-core CPU (one torch thread each): a reduced U-Net and 96 x 128 inputs; the training
# resumes from OUT/press_dp's last checkpoint if it is run again.
set -euo pipefail
out=${1:?usage: scripts/lerobot_worked_example.sh OUT [STEPS]}
steps=${2:-3000}
: "${V2F_LEROBOT_PYTHON:?set V2F_LEROBOT_PYTHON to the python of the LeRobot environment (scripts/lerobot_env.sh)}"
export MUJOCO_GL=${MUJOCO_GL:-egl} OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
mkdir -p "$out"

[ -d "$out/press.zarr" ] || v2f collect --task press --episodes 50 --seed 0 --out "$out/press.zarr" --json \
    > "$out/collect.json"
[ -d "$out/press_lerobot" ] || v2f dataset export-lerobot "$out/press.zarr" --out "$out/press_lerobot" \
    --repo-id v2f/press --json > "$out/export.json"

train=(--dataset.repo_id=v2f/press --dataset.root="$out/press_lerobot" --dataset.video_backend=pyav
    --policy.type=diffusion --policy.device=cpu --policy.push_to_hub=false --output_dir="$out/press_dp"
    --steps="$steps" --batch_size=8 --num_workers=1 --log_freq=50 --save_freq=1000 --seed=0
    --policy.resize_shape='[96,128]' --policy.down_dims='[128,256,512]'
    --policy.noise_scheduler_type=DDIM --policy.num_inference_steps=10)
if [ -f "$out/press_dp/checkpoints/last/pretrained_model/train_config.json" ]; then
    "$V2F_LEROBOT_PYTHON" -m lerobot.scripts.lerobot_train \
        --config_path="$out/press_dp/checkpoints/last/pretrained_model/train_config.json" --resume=true
else
    "$V2F_LEROBOT_PYTHON" -m lerobot.scripts.lerobot_train "${train[@]}"
fi

v2f eval policy --lerobot "$out/press_dp" --task press --trials 20 --seed 10000 --json > "$out/eval_dp.json"
v2f eval policy --controller expert --task press --trials 20 --seed 10000 --json > "$out/eval_expert.json"
v2f eval policy --controller blind --task press --trials 20 --seed 10000 --json > "$out/eval_blind.json"
