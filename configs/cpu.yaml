# CPU preset: the embedded pybullet simulator at 128 px, sized for a 2-core laptop.
# A full collection (10k pretraining frames, 1000 + 100 tasks with depth-4 trees) takes
# about 15 minutes on 2 cores; docs/results.md has the measured figures.
version: 3  # the config layout (interactron migrate upgrades older files)
seed: 0
store: data/cpu
sim:
  backend: bullet
  image_size: 128
  fov_deg: 90.0
  camera_height: 1.5
  camera_pitch_deg: -20.0
  move_step: 0.25
  rotate_step_deg: 30.0
  agent_radius: 0.2
  min_box_area: 16
  domain: default
  world_seed: 0
  n_train_scenes: 100
  n_test_scenes: 20
  clutter: 1.0
  object_scale: 1.0
  shadows: false
collect:
  depth: 4
  min_objects: 3
  n_pretrain_frames: 10000
  n_train_tasks: 1000
  n_test_tasks: 100
  workers: 2
  image_format: jpeg
  image_quality: 92
  max_pose_tries: 500
  pretrain_shard_frames: 50
  max_retries: 2
detector:
  backbone: small
  backbone_channels: [32, 64, 128, 256]
  dilation: false
  d_model: 128
  n_heads: 8
  enc_layers: 2
  dec_layers: 3
  ffn_dim: 512
  dropout: 0.0
  num_queries: 20
  num_classes: 0
  focal: true
  anchor_queries: true
  box_refine: true
  encoder_loss: true
  two_stage: true
  aux_loss: true
  cost_class: 2.0
  cost_bbox: 5.0
  cost_giou: 2.0
  eos_coef: 0.1
  max_detections: 50
pretrain:
  out: runs/cpu/detector
  iterations: 7000  # ~50 minutes on 2 cores at batch 16
  batch_size: 16
  lr: 0.0004
  lr_backbone: 0.0004
  weight_decay: 0.0001
  warmup: 200
  grad_clip: 0.1
  hflip: 0.5
  scale_jitter: 0.2
  colour_jitter: 0.2
  threads: 2
  log_every: 50
  eval_every: 500
  checkpoint_every: 250
supervisor:
  layers: 4
  n_heads: 8
  width: 256  # the paper: 512
  mlp_ratio: 4
  dropout: 0.0  # the paper: 0.1
  image_pool: 2  # 2x2 pooled image tokens a frame (0 = all 8x8 encoder tokens)
  head_layers: 3
  loss_dim: 256
train:
  out: runs/cpu
  detector: runs/cpu/detector
  epochs: 6
  batch_size: 16
  lr_detector: 1.0e-4
  lr_supervisor: 3.0e-4
  lr_policy: 1.0e-4
  warmup: 50
  grad_clip: 1.0
  explore_per_step: 1
  average_last: 2
  feature_dtype: float16
  max_bad_steps: 10
  threads: 1
  log_every: 10
  eval_every: 2
  checkpoint_every: 50
adapt:
  theta: decoder_and_class_head  # see docs/design.md: the box head's curvature caps one step
  alpha: 0.03
  at_test: true
  repeat_first_frame: false
pseudo_label:  # the test-time baselines (read at evaluation only)
  threshold: 0.5
  lr: 0.001
tent:
  lr: 0.1
options:  # departures from the paper's Algorithm 1 (src/interactron/options/)
  theta_frame: first
  theta_first_order: false
  inner_clip: 0.0
  trajectory_cost: ifga
  view_prior: 0.0
  policy_trains_trunk: true  # not the paper's: L_pol also trains the supervisor's trunk, as in
  # the authors' code and in every run shipped for this preset (docs/design.md, departures)
  outer_loss: batch_mean  # not the paper's Σᵢ: the batch's box-weighted mean, as shipped
