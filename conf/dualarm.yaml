# `cnfctl demo dualarm`: one or more rollouts of a hand-written controller on the dual-arm
# peg-in-hole environment (docs/environment.md); writes a GIF and per-step distances (cnfctl/experiments/demos/dualarm_demo.py).
# The `linear` and `scripted` sections are also the defaults of cnfctl/envs/scripted.py.
defaults:
  - dualarm_schema   # the typed schema every value is checked against (cnfctl/schema/commands.py)
  - env: dual_arm
  - tracking: default
  - _self_

# (not `controller`: that name is the config group conf/controller/, so Hydra would read
# `controller=linear` as a group choice)
demo_controller: scripted  # scripted (two-phase inserter) | linear (linear consensus)
seed: 0               # seed of the first episode; episode i uses seed + i
episodes: 1           # rollouts; the GIF shows the first one
out: null             # output folder; null = a new folder runs/demo/dualarm-<timestamp>/
gif_every: 5          # GIF frame stride [env steps] (5 steps = 1/48 s of simulated time)
gif_fps: 24           # GIF playback rate [frames/s]
mlflow: false         # also log params, metrics and the outputs to MLflow (tracking.uri)
experiment: demo-dualarm

linear:               # LinearConsensus: f_p = -k (x_p - x_s) - c v_p, f_s = +k (x_p - x_s) - c v_s
  k: 100.0            # stiffness [N/m] (docs/environment.md: k = 100, c = 10 inserts in at most 9 of 20)
  c: 10.0             # damping [N s/m]

scripted:             # ScriptedInserter: e = (x_p - x_s) - h z, f_p = -k e - c v_p, f_s = +k e - c v_s
  k: 500.0            # stiffness [N/m]
  c: 20.0             # damping [N s/m]
  hover: 0.10         # first set-point h: peg tip this far above the hole's bottom centre [m]
  depth: -0.005       # final set-point of h [m]
  descent_speed: 0.3  # rate at which h is lowered once aligned [m/s]
  xy_tolerance: 0.004 # alignment needed to start descending: horizontal distance to the hover point [m]
  z_tolerance: 0.01   # ... and vertical distance to the hover point [m]
