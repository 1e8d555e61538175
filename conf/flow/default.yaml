# The learned flow phi: R^3 -> R^3 of the CNF policies (docs/method.md, "The flow φ"; cnfctl/core/flows.py).
# The policy files set `layers`/`hidden` to the published sizes (CNF-N 1 x 16, CNF-TI 2 x 16).
layers: 2          # flow depth K, each layer = a pair of RealNVP couplings; 0 = identity flow (ablation)
hidden: 16         # width of the coupling MLPs s and t (2 hidden layers, SELU)
# identity | xavier. "identity" zeroes the last Linear of s and t, so the untrained policy IS
# linear consensus u_i = -k (x_i - x_j) - c xdot_i, which already inserts sometimes at the gains of
# conf/controller/default.yaml (docs/environment.md: ~5-9 of 20 episodes). The prototype's random init
# ("xavier"-like, Jacobian singular values 2.9/1.0/0.37) inserted 0 of 20 at every gain tried.
init: identity
scale_bound: 2.0   # log-scales bounded smoothly: s = b tanh(raw / b)
# A learned per-axis log-scale in front of the couplings, phi(x) = phi_c(diag(e^a) x), a = 0 at the
# start (cnfctl/core/axis_scale.py; odd, so CNF-TI keeps its guarantees). With layers=0 the flow is just
# that diagonal map: linear consensus with learned per-axis gains. Not in the paper.
axis_scale: false
# Where that per-axis scale starts, as gains [N/m] per axis (x, y, z): a_i = 1/2 ln(K_i / k) with
# k = controller.stiffness, so the untrained policy (identity couplings) is linear consensus with
# K = diag(axis_gains). null = a = 0 (K_i = k). Needs axis_scale=true. E.g. [1000,1000,50], the
# gains of the reference linear_best (conf/references.yaml). Not in the paper.
axis_gains: null
# The flow acts on coordinates in units of this length [m]: phi(x) = l phi_c(x / l)
# (cnfctl/core/axis_scale.py, LengthScaledFlow). 1.0 = metres, as the paper. Smaller values let the
# conditioner networks see O(1) inputs (the errors are 0.05-0.3 m), so their weights act at the
# task's scale; the same family of (odd) diffeomorphisms, identity at the start.
length_scale: 1.0
# The order of the axes the flow sees, a permutation of xyz: phi(x) = P^T phi_c(P x) (docs/method.md,
# F6). The first axis named is the first block z_a of every layer's first coupling; with one layer
# (CNF-N) `xyz` makes phi_z independent of the lateral axis y, `yxz` conditions x and z on y.
# xyz is the paper's.
order: xyz
