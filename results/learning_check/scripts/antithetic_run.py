# Exploration only: exploration=gains with antithetic exploration matrices (env 2k+1 runs -theta of
# env 2k) from common start states (envs 2k, 2k+1 seeded alike). Usage: python antithetic_run.py train ...
import os
import sys

import numpy as np

import cnfctl.policies as P
import cnfctl.train as T

SAME = os.environ.get("SAME_STARTS", "1") == "1"


def _reset_for_epoch(model, vec_env, seed, epoch):
    obs = [env.reset(seed=T.epoch_seed(seed, i // 2 if SAME else i, epoch))[0]
           for i, env in enumerate(vec_env.envs)]
    model._last_obs = np.stack(obs).astype(np.float32)
    model._last_episode_starts = np.ones(vec_env.num_envs, dtype=bool)


_sw = P.GainNoise.sample_weights


def sample_weights(self, log_std, batch_size=1):
    _sw(self, log_std, batch_size)
    if batch_size > 1 and batch_size % 2 == 0:
        m = self.exploration_matrices.detach().clone()
        m[1::2] = -m[0::2]
        self.exploration_matrices = m
        self.exploration_mat = m[0]


T._reset_for_epoch = _reset_for_epoch
P.GainNoise.sample_weights = sample_weights
from cnfctl.cli import app  # noqa: E402

app(sys.argv[1:])
