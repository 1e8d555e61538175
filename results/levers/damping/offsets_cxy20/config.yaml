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
  start: best_effort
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
runs:
- 7792f41511ed47318511d231d443012d
- 9f015e5f4ef94d3c9a37725b114d2cc5
- e7b01c2b116445e284f09a2c22044b0a
runs_dir: results/levers/damping/runs
offsets:
- 0.05
- 0.1
- 0.15
- 0.2
- 0.25
- 0.3
directions:
- 1
- -1
trials: 5
seed: 0
out: results/levers/damping/offsets_cxy20
experiment: eval-offsets
trust: false
torch_threads: 1
pool: true
controller: null
learned: true
start_rule: paper
reuse: false
group:
  env: dual_arm
  tracking: default
  launcher: serial
