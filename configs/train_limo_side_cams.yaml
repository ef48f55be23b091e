# LiMo, side-camera variant on D_AUG: front, left and right images, one shared encoder + view embedding.
# The paper's training recipe: batch 16, about 1.4 M steps (16 epochs), fp16 mixed precision on a GPU,
# AdamW + one-cycle (peak lr 1e-4, div_factor 100) from the policy preset.
#   lerobot-train --config_path=configs/train_limo_side_cams.yaml --dataset.repo_id=<your LiMo dataset> \
#       --output_dir=outputs/limo_side_cams [--policy.push_to_hub=true --policy.repo_id=<user>/limo_side_cams]
# Set --steps to 16 epochs of your dataset: 16 * frames_with_supervised_slots / batch_size.
policy:
  type: limo
  cameras: [front, left, right]
  train_goal_sources: [teleop, geometric]
  pretrained_backbone: facebook/dinov2-small
  image_normalization: none
  use_amp: true
  push_to_hub: false
batch_size: 16
steps: 1400000
save_freq: 50000
log_freq: 200
num_workers: 8
