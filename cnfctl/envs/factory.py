"""Building the dual-arm environments that training, evaluation and the demos step.

- :func:`make_env`: one :class:`~cnfctl.envs.dual_arm.DualArmPegInHoleEnv` from the ``env``
  group of a config (PyBullet imported without its build-time banner on stderr);
- :func:`make_vec_env`: several of them in lockstep in this process (SB3's ``DummyVecEnv``
  without its per-step copy of the infos);
- :func:`validate`: the environment's own checks of an ``env`` group, named ``env.<key>``;
- :func:`check_env`: build and reset once, so that what only the environment can see (an
  unreachable ``env.offset``) is a one-line error before any run exists.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from cnfctl.envs.quiet import import_pybullet_quietly

__all__ = ["check_env", "import_pybullet_quietly", "make_env", "make_vec_env", "validate"]


def make_env(env_cfg: Mapping[str, Any], render: bool = False) -> Any:
    """One dual-arm environment with the keys of ``env_cfg`` (``render=True``: ``rgb_array``)."""
    import_pybullet_quietly()
    from cnfctl.envs.dual_arm import DualArmPegInHoleEnv

    return DualArmPegInHoleEnv(render_mode="rgb_array" if render else None, **dict(env_cfg))


def validate(env_cfg: Mapping[str, Any]) -> None:
    """The environment's checks of every key of ``env_cfg`` (``env.<key>=…`` in the message);
    neither PyBullet nor torch is imported for them."""
    from cnfctl.envs.env_config import checked_config

    checked_config(dict(env_cfg), prefix="env.")


def check_env(env_cfg: Mapping[str, Any], seed: int) -> None:
    """Build the environment once and reset it from ``seed`` (one-line ConfigError if the start
    cannot be reached)."""
    env = make_env(env_cfg)
    try:
        env.reset(seed=int(seed))
    finally:
        env.close()


def make_vec_env(make: Callable[[], Any], n: int) -> Any:
    """``n`` environments built by ``make()``, stepped in lockstep in this process."""
    return _lean_dummy_vec_env()([make for _ in range(n)])


def _lean_dummy_vec_env() -> type:
    from stable_baselines3.common.vec_env import DummyVecEnv

    class LeanDummyVecEnv(DummyVecEnv):
        """SB3's DummyVecEnv without its per-step ``deepcopy`` of the infos (~40 us a step).

        The dual-arm env returns fresh info dicts every step, and PPO and our callback read them
        at once, so shallow copies are enough.
        """

        def step_wait(self) -> Any:
            for i, env in enumerate(self.envs):
                obs, self.buf_rews[i], terminated, truncated, info = env.step(self.actions[i])
                self.buf_dones[i] = terminated or truncated
                info["TimeLimit.truncated"] = truncated and not terminated
                if self.buf_dones[i]:
                    info["terminal_observation"] = obs
                    obs, self.reset_infos[i] = env.reset()
                self.buf_infos[i] = info
                self._save_obs(i, obs)
            return (
                self._obs_from_buf(),
                np.copy(self.buf_rews),
                np.copy(self.buf_dones),
                [dict(info) for info in self.buf_infos],
            )

    return LeanDummyVecEnv
