# The shipped `small` model: SmolLM2-135M-Instruct (all 30 layers, LoRA r=16) + small encoders,
# sized to train on a 2-core CPU. From nothing (data, stages 0, 1, 1 continued, 2 and every
# evaluation table; resumable):
#   make train TRAIN_ARGS="--ship"
# Wall times per step: README, "Training and evaluation".
preset: small
use_fusion: true
llm_input: none          # the LLM reads the instruction only: with its side frozen at this budget,
                         # point tokens through an untrained projector only perturb <AFF_j>
                         # (a pan's mask flips handle/rim with the sampling); geometry reaches
                         # the tokens through the fusion (docs/results.md); paper: point
llm_max_layers: 30       # all of them: open-set names land near their training synonyms only in
                         # the last layers (bench/open_vocab_probe.py); 8 halves a step, quarters a query
num_points: 1024         # the predictor resamples any cloud to this many points (FPS)
point_backbone_channels: [64, 96, 128]  # f_PB in 3 stages (the preset: 2); held-out mug-handle
                         # part IoU after 2500 stage-1 steps: 0.42 with 2 stages, 0.63 with 3
model_seed: 0
data_dir: data/train      # relative paths are taken from the working directory
output_dir: runs/small
seed: 0
include_partial: true
instructions: mixed      # stage 2 asks in the templates' words or in everyday words at even odds
                         # (voxafford_core/data/grammar.py: commands, questions, indirect
                         # requests, with and without the object's and part's name, typos);
                         # never an open-set name nor a held-out phrasing
hold_out_ood: true       # stage 2 never sees the OOD_PAIRS (a mug's wrap_grasp, a knife's stab,
                         # ...), so `evaluate --split ood` measures pairs never trained together
mixed_precision: "no"    # bf16 autocast is ~9x slower than fp32 on a CPU without AVX512-BF16
log_every: 10
save_every: 25
stage0:
  vqvae_steps: 60
  vqvae_batch_size: 2
  vqvae_lr: 0.002
  pointbert_steps: 150
  pointbert_batch_size: 16
  pointbert_lr: 0.001
stage1:                  # part segmentation of f_PB and f_AFD
  steps: 2500            # held-out part IoU 0.55 after 1500 steps, 0.62 after 2500 (2-stage f_PB).
                         # The shipped model continues this stage for 2500 more steps at lr 5e-4
                         # (init_from + stage1.prompt_teacher): held-out part IoU 0.634 -> 0.681,
                         # open-set mIoU^i 38.5 -> 40.9 (docs/results.md)
  prompt: part_embedding # a learned prompt per part name (see StageConfig.prompt)
  batch_size: 2          # shapes per step ...
  queries_per_shape: 4   # ... each asked for up to 4 of its parts
  lr: 0.001
  query_lr_scale: 0.05   # no effect with part_embedding: the part prompts train at lr
  warmup_steps: 10
  lambda_ce: 0.0
  lambda_bce: 2.0
  lambda_dice: 1.0
stage2:
  steps: 600
  # The LLM side stays as it is (LoRA at its zero start): on this CPU budget, training it makes
  # every query's <AFF_j> state alike within a few dozen steps (docs/results.md).
  frozen_groups: [lora, aff_tokens, scene_projector]
  fit_prompt_head: true  # start the token projection at stage 1's part prompts ...
  text_fit_instructions: 8000  # ... trained on 8000 fresh training instructions, text only
  text_fit_steps: 1500   # (the LLM reads no points): on other draws of the grammar a query's
                         # prompt is nearest its own parts' for 90 % with 4000 of them, 73 %
                         # after stage 2 from a least-squares start of the last layer on the
                         # shapes' 1413 queries; the share grew with their number
                         # (docs/results.md)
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
  unnamed_fraction: 0.0  # the grammar leaves the object unnamed itself ("it", "this")
  fit_fusion: true       # W_j start at a least-squares fit (off zero) and the gates at 0.5
presence:                # fitted after stage 2 on the frozen model (voxafford_core.training.presence):
  instructions: 8000     # P(category | points) x P(affordance | request) x the categories'
  steps: 1500            # affordances in the training data, each classifier reading one side
