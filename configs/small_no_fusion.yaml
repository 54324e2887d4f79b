# The paper's key ablation at the same budget as configs/small.yaml: no voxel-token fusion
# (t_hat = t). Stages 0-1 do not depend on the switch, so this run starts from the full run's
# stage-1 checkpoint and runs stage 2 only:
#   python -m voxafford_core.training.train --config configs/small_no_fusion.yaml --stage 2
# (for the shipped model's continued stage 1, pass init_from= and stage2.prompt_teacher= of that
# run: README, "Training and evaluation")
preset: small
use_fusion: false
llm_input: none          # as the full run
llm_max_layers: 30
num_points: 1024
point_backbone_channels: [64, 96, 128]  # the architecture of the full run's stage 1
model_seed: 0
init_from: runs/small/stage1/model   # the full run's stage 1 (configs/small.yaml output_dir)
data_dir: data/train
output_dir: runs/small_no_fusion
seed: 0
include_partial: true
instructions: mixed      # as the full run
hold_out_ood: true
mixed_precision: "no"
log_every: 10
save_every: 25
stage2:
  steps: 600
  # The LLM side stays as it is (LoRA at its zero start): on this CPU budget, training it makes
  # every query's <AFF_j> state alike within a few dozen steps (docs/results.md).
  frozen_groups: [lora, aff_tokens, scene_projector]
  fit_prompt_head: true  # the token projection started at stage 1's part prompts, trained on
  text_fit_instructions: 8000  # 8000 fresh training instructions, text only, as the full run
  text_fit_steps: 1500
  prompt_teacher: runs/small/stage1/part_prompts.safetensors  # the full run's stage 1
  batch_size: 2
  queries_per_shape: 4   # up to 4 affordances of each shape in one step
  lr: 0.0003             # fusion, f_PB, f_AFD
  query_lr_scale: 0.1    # token projection and prompt at 3e-5: Adam at 1e-3 undoes the fit in 20 steps
  warmup_steps: 20
  lambda_ce: 0.0         # no answer text to learn with the LLM side frozen
  lambda_bce: 2.0
  lambda_dice: 1.0
  lambda_align: 2.0      # keep each query's prompt near its parts' stage-1 prompt
  pos_weight: 1.0
  prompt_mean_share: 0.5 # half the fitted prompt starts in the token aggregation, as the mean of
                         # the enhanced tokens (the same p_aff), so the fusion reaches p_aff from
                         # step 1; at 0 its gates close and it changes no mask (docs/results.md)
  unnamed_fraction: 0.0  # as the full run
