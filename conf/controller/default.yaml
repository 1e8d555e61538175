# Gains of the CNF controllers = the mean action of the CNF policies (docs/method.md, "Controllers"; cnfctl/core/controllers.py).
# Convention (shared by the whole code base): with an identity flow both CNF-N (unnormalized
# Laplacian of the 2 agents) and CNF-TI reduce to linear consensus
#     u_i = -stiffness (x_i - x_j) - damping xdot_i .
# So `stiffness` is the k of that law, not the prototype's K (its CNF-TI with L/2 gave k = K/2, and
# its CNF-N multiplied by K twice).
#
# Why 100 / 10 and not the prototype's K = 25, D = 1: that is linear consensus with k ~ 12.5, c ~ 1,
# a regime that never closes the gap in 250 steps, so PPO never saw a single insertion.
# k = 100, c = 10 with an identity flow inserts in up to ~9 of 20 untrained episodes: exploration
# has a signal to learn from. Forces are clipped to the action box (+-10 N) by PPO anyway.
stiffness: 100.0
damping: 10.0
# constant: D' = damping * I.  flow: D' = J^T (damping I) J where phi is evaluated (the prototype's
# default). Constant is the default: with an identity-initialised flow both are equal at the start,
# and constant damping keeps the damping independent of what the flow learns (one lever at a time).
damping_kind: constant
# Per-axis constant damping D' = diag(c_x, c_y, c_z) [N s/m] in world axes, instead of `damping` on
# every axis; null = damping I. Needs damping_kind=constant. Positive entries keep the
# passivity of both controllers (V-dot = -sum_i xdot_i^T D' xdot_i <= 0; docs/method.md). E.g.
# [10,10,20]: the vertical swing near consensus damped harder than the lateral approach. Not in
# the paper.
axis_damping: null
# Smooth saturation of the mean force, b tanh(u / b) per component [N]; null = none (the env clips
# at env.force_limit anyway). With k = 100 the unsaturated mean is often far beyond +-10 N, where
# the env's clipping makes the return independent of it (no policy gradient); e.g.
# controller.saturation=${env.force_limit} keeps the mean inside the action box. Not in the paper.
saturation: null
