# The paper's configuration: AI2-THOR at 300 px, DETR-R50 DC5 (d_model 256, 8 heads, 6 + 6
# layers, FFN 2048, 50 queries, 1235 classes + no-object), DETR's own losses and recipe.
extends: thor.yaml
store: data/thor
detector:
  backbone: resnet50
  dilation: true
  position: detr  # DETR's normalised sine positions (the paper is silent; its checkpoints')
  d_model: 256
  n_heads: 8
  enc_layers: 6
  dec_layers: 6
  ffn_dim: 2048
  dropout: 0.1
  num_queries: 50
  num_classes: 1235
  focal: false
  anchor_queries: false
  box_refine: false
  encoder_loss: false
  two_stage: false
  aux_loss: true
  cost_class: 1.0
  cost_bbox: 5.0
  cost_giou: 2.0
  eos_coef: 0.1
  max_detections: 50
pretrain:
  out: runs/paper/detector
  iterations: 300000
  batch_size: 16
  lr: 0.0001
  lr_backbone: 0.00001
  weight_decay: 0.0001
  warmup: 0
  grad_clip: 0.1
  threads: 8
supervisor:
  layers: 4
  n_heads: 8
  width: 512
  mlp_ratio: 4
  dropout: 0.1
  image_pool: 0  # every encoder token (19 x 19 a frame)
  head_layers: 3
  # where the paper is silent, the authors' architecture (docs/release-weights.md):
  loss_dim: 1  # one output a detection token
  out_proj: true  # GPT's bias-free projection after the final norm
  policy_in_loss: true  # the learned loss's pass holds the policy tokens too
train:
  out: runs/paper
  detector: runs/paper/detector
  epochs: 2000
  batch_size: 16
  lr_detector: 1.0e-5
  lr_supervisor: 1.0e-4
  lr_policy: 1.0e-4
  warmup: 0
  grad_clip: 1.0
  average_last: 500
  threads: 8
  checkpoint_every: 500
  eval_every: 100
adapt:
  theta: decoder_and_heads
  alpha: 1.0e-3
options:  # Algorithm 1 as the paper writes it (docs/design.md, departures from Algorithm 1)
  policy_trains_trunk: false  # line 15 steps φ on L_det, line 16 ρ (policy tokens, head) on L_pol
  outer_loss: task_sum  # Σᵢ of each task's own DETR loss
