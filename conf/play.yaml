# `cnfctl play RUN`: deterministic rollouts of a trained policy; a GIF of the first episode and the
# final distance and success of every episode (cnfctl/experiments/inspection/play.py).
defaults:
  - play_schema   # the typed schema every value is checked against (cnfctl/schema/commands.py)
  - env: dual_arm
  - tracking: default
  - _self_

run: null             # a run folder (with model.zip) or a run id found below runs_dir
runs_dir: runs/train  # where run ids are looked up (recursively)
offset: 0.0           # vertical displacement of both start targets [m]
episodes: 1           # rollouts; episode i starts from reset(seed=seed + i); the GIF shows the first
seed: 0
out: null             # output folder; null = runs/play/<run id>/<timestamp>/
gif_every: 5          # GIF frame stride [env steps] (as `cnfctl demo dualarm`)
gif_fps: 24           # GIF playback rate [frames/s]
trust: false          # true: also load a model.zip only unpickling can (SB3's load: runs any code in it)
torch_threads: 1
env:
  start: best_effort  # an offset out of the arms' reach starts where the IK lands (as eval-offsets)
  # The GIF's camera: beside the socket, slightly above, so the peg is seen going into the hole.
  render_width: 640
  render_height: 480
  camera_target: [0.24, 0.36, 0.50]
  camera_distance: 0.75
  camera_yaw: 90.0
  camera_pitch: -25.0
