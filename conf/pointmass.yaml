# `cnfctl demo pointmass`: point-mass consensus experiments (docs/method.md, "Point-mass demos"; paper Figs. 4-5).
# Every CLI option of the demo is one of these keys; `key=value` overrides reach all of them.
defaults:
  - pointmass_schema   # the typed schema every value is checked against (cnfctl/schema/commands.py)
  - tracking: default
  - _self_

n: 4                  # number of agents (>= 2)
d: 2                  # dimension of each agent's position
controller: cnf_n     # cnf_n (Theorem 1) | cnf_ti (Theorem 2; n > 2 runs the tree form)
graph: complete       # complete | path | ring | star | custom (then set `adjacency`)
adjacency: null       # custom graph: a 0/1 symmetric n x n list of lists
normalize: false      # use L / n instead of L
layers: 2             # flow depth K (each layer = a pair of couplings); 0 = identity flow
hidden: 16            # width of the coupling MLPs
init: xavier          # flow weights: xavier (random, as the paper's demos) | identity
flow_gain: 0.3       # xavier only: last-layer weights of s and t scaled by this; deep random flows
                     # with gain 1 have Jacobians up to ~1e4 (6 layers), too stiff for a fixed step
stiffness: 10.0       # consensus gain k (see README: with an identity flow u_i = -k (x_i - x_j) - c xdot_i)
damping: 1.0          # damping c, D_i = c I
damping_kind: constant  # constant | flow (J^T D J)
mass: 0.1             # m_i of every agent
instances: 5          # independent random initial states
steps: 2000           # integration steps
dt: 0.01              # fixed step size [s]
integrator: rk4       # rk4 | euler (semi-implicit)
init_pos_scale: 1.0   # initial positions ~ U(-scale, scale)^d
init_vel_scale: 1.0   # initial velocities ~ U(-scale, scale)^d
seed: 0
translate: false      # Fig. 5b: rerun every instance with both agents translated by `translation`
translation: [2.0, -1.0]
out: null             # output folder; null = a new folder under runs/demo/
experiment: demo-pointmass
