# Exploration only: the policy acts every K physics steps (action repeat / zero-order hold), the
# episode is still 250 physics steps. Usage (K from the environment variable REPEAT):
#   REPEAT=10 .venv/bin/python results/learning_check/scripts/action_repeat_run.py train ...
# Note: env_steps in metrics.csv count decisions here (physics steps = K x that).
"""Experiment: action repeat K (rewards and reward terms summed over the K physics steps)."""
import os
import sys

import gymnasium as gym

import cnfctl.train as T

K = int(os.environ.get("REPEAT", "10"))


class ActionRepeat(gym.Wrapper):
    def step(self, action):
        total, terms = 0.0, {}
        for _ in range(K):
            obs, r, term, trunc, info = self.env.step(action)
            total += r
            for k, v in info.get("reward_terms", {}).items():
                terms[k] = terms.get(k, 0.0) + v
            if term or trunc:
                break
        info["reward_terms"] = terms
        return obs, total, term, trunc, info


_make_env = T.make_env
T.make_env = lambda cfg: ActionRepeat(_make_env(cfg))
_spe = T.steps_per_epoch
T.steps_per_epoch = lambda cfg: _spe(cfg) // K
from cnfctl.cli import app  # noqa: E402

app(sys.argv[1:])
