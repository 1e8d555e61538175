"""Building the dual-arm environments that training, evaluation and the demos step.

- :func:`make_env`: one :class:`~cnfctl.envs.dual_arm.DualArmPegInHoleEnv` from the ``env``
  group of a config, an :class:`~cnfctl.schema.env.EnvSettings` or a mapping of overrides of
  ``conf/env/dual_arm.yaml`` (checked by :func:`~cnfctl.schema.env.env_settings`, named
  ``env.<key>``; PyBullet imported without its build-time banner on stderr);
- :func:`make_vec_env`: several of them in lockstep (SB3's ``DummyVecEnv`` without its per-step
  copy of the infos), in this process or spread over ``workers`` processes
  (:mod:`cnfctl.envs.workers`);
- :func:`check_env`: build and reset once, so that what only the environment can see (an
  unreachable ``env.offset``) is a one-line error before any run exists.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from cnfctl.envs import workers as env_workers
from cnfctl.envs.quiet import import_pybullet_quietly
from cnfctl.schema.env import EnvSettings, env_settings

__all__ = [
    "check_env",
    "import_pybullet_quietly",
    "make_env",
    "make_vec_env",
    "step_and_reset",
]


def make_env(env: EnvSettings | Mapping[str, Any], render: bool = False) -> Any:
    """One dual-arm environment with the settings ``env`` (or the defaults with the overrides
    ``env``, a one-line ConfigError naming ``env.<key>`` for a bad one; ``render=True``:
    ``rgb_array``)."""
    settings = env_settings(env, prefix="env.")
    import_pybullet_quietly()
    from cnfctl.envs.dual_arm import DualArmPegInHoleEnv

    return DualArmPegInHoleEnv(render_mode="rgb_array" if render else None, settings=settings)


def check_env(env: EnvSettings | Mapping[str, Any], seed: int) -> None:
    """Build the environment once and reset it from ``seed`` (one-line ConfigError if the start
    cannot be reached)."""
    made = make_env(env)
    try:
        made.reset(seed=int(seed))
    finally:
        made.close()


def make_vec_env(make: Callable[[], Any], n: int, workers: int = 1) -> Any:
    """``n`` environments built by ``make()``, stepped in lockstep: in this process, or with
    ``workers > 1`` env ``i`` in worker process ``i mod workers`` (``make`` picklable then;
    :mod:`cnfctl.envs.workers`), the episodes the same bit for bit."""
    if workers <= 1:
        return _lean_dummy_vec_env()([make for _ in range(n)])
    envs = env_workers.make_envs(make, n, workers)
    try:
        return _lean_dummy_vec_env()([lambda env=env: env for env in envs])
    except BaseException:
        env_workers.close(envs)
        raise


def step_and_reset(env: Any, action: Any) -> tuple[Any, float, bool, dict[str, Any], Any]:
    """One step of a vec env's env: ``(obs, reward, done, info, reset_info)``; a finished
    episode's last observation goes to ``info["terminal_observation"]`` and the env is reset
    (``obs`` is then the new episode's, ``reset_info`` its info; None otherwise)."""
    obs, reward, terminated, truncated, info = env.step(action)
    done = terminated or truncated
    info["TimeLimit.truncated"] = truncated and not terminated
    reset_info = None
    if done:
        info["terminal_observation"] = obs
        obs, reset_info = env.reset()
    return obs, reward, done, info, reset_info


def _lean_dummy_vec_env() -> type:
    from stable_baselines3.common.vec_env import DummyVecEnv

    class LeanDummyVecEnv(DummyVecEnv):
        """SB3's DummyVecEnv without its per-step ``deepcopy`` of the infos (~40 us a step),
        its envs stepped at once in their worker processes if they have any.

        The dual-arm env returns fresh info dicts every step, and PPO and our callback read them
        at once, so shallow copies are enough.
        """

        def step_wait(self) -> Any:
            steps = env_workers.each(self.envs, step_and_reset, [(a,) for a in self.actions])
            for i, (obs, reward, done, info, reset_info) in enumerate(steps):
                self.buf_rews[i], self.buf_dones[i], self.buf_infos[i] = reward, done, info
                if reset_info is not None:
                    self.reset_infos[i] = reset_info
                self._save_obs(i, obs)
            return (
                self._obs_from_buf(),
                np.copy(self.buf_rews),
                np.copy(self.buf_dones),
                [dict(info) for info in self.buf_infos],
            )

        def close(self) -> None:
            super().close()
            env_workers.close(self.envs)

    return LeanDummyVecEnv
