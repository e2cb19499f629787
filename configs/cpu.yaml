# CPU preset: the embedded pybullet simulator at 128 px, sized for a 2-core laptop.
# A full collection (10k pretraining frames, 1000 + 100 tasks with depth-4 trees) takes
# about half an hour on 2 cores; see README for measured figures.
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
