# The paper's key ablation at the same budget as configs/small.yaml: no voxel-token fusion
# (t_hat = t). Stages 0-1 do not depend on the switch, so this run starts from the full run's
# stage-1 checkpoint and runs stage 2 only:
#   python -m voxafford_core.training.train --config configs/small_no_fusion.yaml --stage 2
preset: small
use_fusion: false
llm_max_layers: 8
num_points: 1024
model_seed: 0
init_from: /tmp/vtrain/final7_full/stage1/model
data_dir: /tmp/vtrain/data_seed1
output_dir: /tmp/vtrain/final7_no_fusion
seed: 0
include_partial: true
mixed_precision: "no"
log_every: 10
save_every: 25
stage2:
  steps: 700
  frozen_groups: [point_backbone, decoder]  # kept from stage 1: the query path learns to drive them
  batch_size: 2
  queries_per_shape: 4   # up to 4 affordances of each shape in one step
  lr: 0.001
  query_lr_scale: 1.0
  warmup_steps: 20
  lambda_ce: 1.0
  lambda_bce: 2.0
  lambda_dice: 1.0
  pos_weight: 1.0
