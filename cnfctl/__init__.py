"""cnfctl: consensus-based normalizing-flow (CNF) control for multi-robot coordination.

"CNF" here means *consensus normalizing flow* — a learned RealNVP diffeomorphism that shapes the
transient of a consensus controller — not a continuous normalizing flow.
"""

__version__ = "0.1.0"
