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
  thor_executable: null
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
detector:
  backbone: small
  backbone_channels:
  - 32
  - 64
  - 128
  - 256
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
  iterations: 7000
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
  width: 256
  mlp_ratio: 4
  dropout: 0.0
  image_pool: 2
  head_layers: 3
  loss_dim: 256
train:
  out: runs/cpu
  detector: checkpoints/cpu/detector
  epochs: 6
  batch_size: 16
  lr_detector: 0.0001
  lr_supervisor: 0.0003
  lr_policy: 0.0001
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
  theta: decoder_and_class_head
  alpha: 0.03
  repeat_first_frame: false
options:
  inner_clip: 0.0
  theta_frame: first
  trajectory_cost: ifga
version: 3
pseudo_label:
  threshold: 0.5
  lr: 0.001
tent:
  lr: 0.1
