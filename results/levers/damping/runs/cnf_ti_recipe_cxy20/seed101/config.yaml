flow:
  layers: 2
  hidden: 16
  init: identity
  scale_bound: 2.0
  axis_scale: true
  axis_gains:
  - 1000
  - 1000
  - 150
  length_scale: 1.0
  order: xyz
controller:
  stiffness: 100.0
  damping: 10.0
  damping_kind: constant
  axis_damping:
  - 20
  - 20
  - 10
  saturation: null
policy:
  name: cnf_ti_recipe_cxy20
  kind: cnf_ti
env:
  time_step: 0.004166666666666667
  gravity: -9.81
  horizon: 250
  force_limit: 10.0
  success_threshold: 0.01
  reward_distance: 1.0
  reward_velocity: 0.1
  reward_force: 0.001
  reward_terminal: 10.0
  socket_base:
  - 0.0
  - 0.8
  - 0.0
  peg_base:
  - 0.0
  - 0.0
  - 0.0
  socket_target:
  - 0.25
  - 0.5
  - 0.4
  socket_euler:
  - 1.5707963267948966
  - -1.5707963267948966
  - 0.0
  peg_target:
  - 0.25
  - 0.25
  - 0.7
  peg_euler:
  - 3.141592653589793
  - 0.0
  - 0.0
  start_noise: 0.05
  offset: 0.0
  start: exact
  socket_home:
  - -0.145
  - -0.918
  - -0.202
  - -2.632
  - -1.771
  - 1.81
  - 2.513
  peg_home:
  - 0.258
  - -0.647
  - 0.282
  - -1.574
  - 0.21
  - 0.976
  - 1.39
  joint_limits: false
  ik_tolerance: 0.001
  ik_orientation_tolerance: 0.01
  k_r: 30.0
  k_d: 1.5
  kinematics_cache_tolerance: 1.0e-06
  finger_opening: 0.02
  finger_force: 50.0
  friction: 0.05
  peg_radius: 0.023
  peg_height: 0.08
  peg_mass: 0.1
  socket_urdf: socket.urdf
  socket_hole: 0.05
  socket_box:
  - 0.1
  - 0.05
  - 0.05
  socket_mass: 0.05
  peg_grip:
  - 0.0
  - 0.0
  - 0.06
  socket_grip:
  - 0.025
  - 0.0
  - 0.02
  constraint_force: 2000.0
  blowup_limit: 100.0
  render_width: 320
  render_height: 240
  camera_target:
  - 0.22
  - 0.42
  - 0.48
  camera_distance: 1.3
  camera_yaw: 50.0
  camera_pitch: -25.0
train:
  epochs: 125
  episodes_per_epoch: 32
  n_envs: 32
  checkpoint_every: 5
  eval_every: 5
  eval_episodes: 20
  eval_seed: 1000000
  heldout_episodes: 100
  heldout_seed: 3000000
  torch_threads: 1
algo:
  name: ars
  n_delta: 16
  n_top: 8
  delta_std: 0.03
  learning_rate: 0.02
  lr_final: 1.0
  delta_std_final: 1.0
  episodes_per_direction: 1
  starts: stratified
  fitness: returns
  normalize_observations: false
  search: couplings
  warm_start_epochs: 0
  select: best
  validation_starts: wide
  select_epochs: 20
  snapshot_every: 5
seed: 101
experiment: lev_cxy20
group:
  flow: default
  controller: default
  policy: cnf_ti
  env: dual_arm
  train: default
  algo: ars
  exploration: white
  tuned: null
  experiment: recipe
