"""The dual-arm environment's reward and success (docs/environment.md, "Reward and success").

Per step, with the weights ``reward_distance``, ``reward_velocity``, ``reward_force`` and
``reward_terminal`` of ``conf/env/dual_arm.yaml`` (1, 0.1, 1e-3, 10 by default)::

    r = -|p_s - p_p| - 0.1 (|v_s| + |v_p|) - 1e-3 (|f_s| + |f_p|)   (last step: - 10 |p_s - p_p|)

An episode is a success if ``|p_s - p_p| < success_threshold`` at its last step. A state that is
not finite, or absurd (any component beyond ``blowup_limit``), is a physics blow-up: the episode
ends with the distance term and the terminal penalty of the last finite distance, no velocity term.

>>> w = (1.0, 0.1, 1e-3, 10.0)
>>> s = [0.0, 0, 0, 0, 0, 0, 0.3, 0.4, 0, 0, 0, 0]
>>> terms = reward_terms(s, [0.0] * 6, truncated=True, weights=w)
>>> terms["distance"], terms["terminal"], total(terms)
(-0.5, -5.0, -5.5)
>>> blew_up([float("nan")] * 12, 1e3), blew_up(s, 1e3)
(True, False)
"""

from __future__ import annotations

import math

from cnfctl.envs.geometry import dist

#: The weights ``(distance, velocity, force, terminal)`` of the reward's terms.
Weights = tuple[float, float, float, float]


def force_term(f: list[float], w_f: float) -> float:
    """``-w_f (|f_s| + |f_p|)`` of the (clipped) forces ``f = [f_s, f_p]``."""
    return -w_f * (
        math.sqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2])
        + math.sqrt(f[3] * f[3] + f[4] * f[4] + f[5] * f[5])
    )


def blew_up(s: list[float], bound: float) -> bool:
    """Is the state ``s`` not finite, or beyond ``bound`` in some component?"""
    return not (math.isfinite(sum(s)) and -bound < min(s) and max(s) < bound)


def reward_terms(s: list[float], f: list[float], truncated: bool, weights: Weights) -> dict:
    """The terms ``distance``, ``velocity``, ``force``, ``terminal`` of one step that reached the
    state ``s = [p_s, v_s, p_p, v_p]`` under the forces ``f`` (``truncated``: the last step)."""
    w_d, w_v, w_f, w_T = weights
    d = dist(s)
    vel = -w_v * (
        math.sqrt(s[3] * s[3] + s[4] * s[4] + s[5] * s[5])
        + math.sqrt(s[9] * s[9] + s[10] * s[10] + s[11] * s[11])
    )
    term = -w_T * d if truncated else 0.0
    return {"distance": -w_d * d, "velocity": vel, "force": force_term(f, w_f), "terminal": term}


def blowup_terms(d: float, f: list[float], weights: Weights) -> dict:
    """The terms of a step whose physics blew up, from the last finite distance ``d``."""
    w_d, _, w_f, w_T = weights
    return {
        "distance": -w_d * d,
        "velocity": 0.0,
        "force": force_term(f, w_f),
        "terminal": -w_T * d,
    }


def total(terms: dict) -> float:
    """The step's reward: the sum of its terms (in the order distance, velocity, force,
    terminal)."""
    return terms["distance"] + terms["velocity"] + terms["force"] + terms["terminal"]


def is_success(d: float, threshold: float) -> bool:
    """Is the distance ``d`` [m] below the success threshold?"""
    return d < threshold
