# Dual-arm peg-in-hole environment (docs/environment.md), cnfctl/envs/dual_arm.py.
# Every key can be overridden: DualArmPegInHoleEnv(horizon=100), gymnasium.make(
# "cnfctl/DualArmPegInHole-v0", horizon=100), or from Hydra as env.horizon=100. Unknown keys are
# rejected. Frames: world z is up; "grasp frame" = the Panda's panda_grasptarget link (the point
# between the fingertips, axes of panda_hand: z_H points out of the hand, fingers open along y_H).

# --- simulation -------------------------------------------------------------------------------
time_step: 0.004166666666666667   # physics step [s] = 1/240; one env step = one physics step
gravity: -9.81                    # world z gravity [m/s^2] (the reference prototype used -10)
horizon: 250                      # steps per episode, then truncated=True (T = 250)

# --- action and reward ------------------------------------------------------------------------
force_limit: 10.0                 # action bound per component [N]; actions are clipped to +-force_limit
success_threshold: 0.01           # success: distance |p_s - p_p| below this at the last step [m]
reward_distance: 1.0              # per-step weight of -|p_s - p_p|
reward_velocity: 0.1              # per-step weight of -(|v_s| + |v_p|)
reward_force: 0.001               # per-step weight of -(|f_s| + |f_p|), forces after clipping
reward_terminal: 10.0             # extra weight of -|p_s - p_p| at the last step

# --- robots -----------------------------------------------------------------------------------
socket_base: [0.0, 0.8, 0.0]      # base of the "left" Panda that holds the socket [m], identity orientation
peg_base: [0.0, 0.0, 0.0]         # base of the "right" Panda that holds the peg [m], identity orientation
socket_target: [0.25, 0.50, 0.40] # start target of the left grasp frame [m] (ref)
socket_euler: [1.5707963267948966, -1.5707963267948966, 0.0]  # its roll, pitch, yaw [rad]: (pi/2, -pi/2, 0)
peg_target: [0.25, 0.25, 0.70]    # start target of the right grasp frame [m] (ref)
peg_euler: [3.141592653589793, 0.0, 0.0]  # its roll, pitch, yaw [rad]: (pi, 0, 0), hand pointing down
start_noise: 0.05                 # each start target += U(-start_noise, +start_noise) in x and y [m]
offset: 0.0                       # vertical displacement added to both start targets [m] (docs/experiments.md, "Table I")
# How starts are reached. exact: every start target within ik_tolerance, else the offset is refused
# (training). best_effort: where the IK lands from the same rest pose when a target is out of reach
# (hand kept pointing down first, then as close as it gets); refused only below the floor or with
# the arms in collision. Each reset reports the displacement actually reached (info["start_dz"]).
start: exact
socket_home: [-0.145, -0.918, -0.202, -2.632, -1.771, 1.810, 2.513]  # IK seed of the left arm, joints 1-7 [rad] (ref)
peg_home: [0.258, -0.647, 0.282, -1.574, 0.210, 0.976, 1.390]          # IK seed of the right arm [rad] (ref)
joint_limits: false               # enforce the Panda URDF joint limits? The start poses need the left
                                  # wrist slightly beyond them (joint 7 ~3.0 > 2.967 rad); false = widened
ik_tolerance: 0.001               # max position residual of the start IK [m]; larger -> ConfigError
ik_orientation_tolerance: 0.01    # max orientation residual of the start IK [rad]
k_r: 30.0                         # orientation stiffness per unit of quaternion error [N m]
k_d: 1.5                          # joint damping [N m s/rad]
kinematics_cache_tolerance: 1.0e-6  # reuse Jacobians and gravity torques while no joint moved more than
                                  # this [rad] since they were evaluated (errors ~1e-6 relative); 0 = never
finger_opening: 0.02              # both finger joints of both hands, locked by position control [m]
finger_force: 50.0                # max force of that position control [N]

# --- objects ----------------------------------------------------------------------------------
friction: 0.05                    # lateral, spinning and rolling friction of peg and socket (ref)
peg_radius: 0.023                 # peg cylinder radius [m]
peg_height: 0.08                  # peg cylinder height [m]
peg_mass: 0.1                     # peg mass [kg]
socket_urdf: socket.urdf          # socket asset, relative to cnfctl/envs/assets/ (or an absolute path)
socket_hole: 0.05                 # side of the square hole [m]; checked against the URDF
socket_box: [0.1, 0.05, 0.05]     # size of each of the four boxes around the hole [m]; checked
socket_mass: 0.05                 # socket mass [kg]; checked against the URDF
# Where the objects sit in their grasp frames (chosen to reproduce the prototype's start geometry,
# docs/environment.md: peg tip ~17.5 cm above and ~23 cm to the -y side of the socket reference point).
peg_grip: [0.0, 0.0, 0.06]        # peg centre in the right grasp frame [m]; peg axis along z_H
socket_grip: [0.025, 0.0, 0.02]   # hole bottom centre in the left grasp frame [m]; hole axis along x_H (up)
constraint_force: 2000.0          # max force of the fixed hand-object constraints [N]
blowup_limit: 100.0               # |observation| above this (or non-finite) -> terminated, physics_blowup

# --- rendering (TinyRenderer, headless) --------------------------------------------------------
render_width: 320                 # image width [px]
render_height: 240                # image height [px]
camera_target: [0.22, 0.42, 0.48] # point the camera looks at [m]
camera_distance: 1.3              # [m]
camera_yaw: 50.0                  # [deg]
camera_pitch: -25.0               # [deg]
