# Reference controllers (docs/environment.md, "Reference ceilings"): hand-written controllers,
# NOT learners, evaluated through the same tables as the trained policies, so every Table I cell
# and every start can be read next to what a hand-set controller achieves there
# (`cnfctl eval-offsets controller=[scripted,linear_best]`, `cnfctl eval-heldout controller=...`).
# cnfctl/experiments/evaluation/references.py builds them from cnfctl/envs/scripted.py.
#
# kind: scripted = the two-phase inserter (hover above the hole, then descend; ScriptedInserter),
#       linear   = linear consensus with per-axis gains (LinearConsensus; CNF-TI with an identity flow).
defaults:
  - references_schema   # the typed schema every value is checked against (cnfctl/schema/commands.py)
  - _self_

scripted:
  # Tuned for speed on starts of the TRAINING distribution only (offset 0, reset seeds
  # 5000000 + j, j < 20, disjoint from the evaluation, validation, held-out and Table I starts;
  # tests/test_heldout.py): scripts/tune_references.py, results/references/tuning_coarse.csv then
  # tuning_fine.csv. The chosen setting inserts 20/20 there in 138 steps on average (max 166);
  # the demo's (conf/dualarm.yaml: k 500, descent 0.3 m/s) takes 226 (xy_tolerance 0.008).
  kind: scripted
  k: 2000.0           # stiffness [N/m] (the 10 N force limit clips it far from the set-point)
  c: 20.0             # damping [N s/m]
  hover: 0.10         # first set-point: peg tip this far above the hole's bottom centre [m]
  depth: -0.005       # final set-point [m]
  descent_speed: 1.0  # rate at which the set-point is lowered once aligned [m/s]
  xy_tolerance: 0.016 # alignment needed to descend: horizontal distance to the hover point [m]
  z_tolerance: 0.01   # ... and vertical distance [m]
linear_best:
  # The best hand-set linear consensus found (results/learning_check/EXPLORATION.md, session 2:
  # K = diag(k_xy, k_xy, k_z), k_xy = 1000, k_z = 50, c = 10 inserts 20/20 seeded starts).
  kind: linear
  k: [1000.0, 1000.0, 50.0]  # stiffness per axis x, y, z [N/m]
  c: 10.0                    # damping [N s/m]
