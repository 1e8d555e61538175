"""Simulation environments. Importing this package registers the gymnasium id
``"cnfctl/DualArmPegInHole-v0"`` (docs/environment.md) ->
:class:`cnfctl.envs.dual_arm.DualArmPegInHoleEnv`.

>>> import gymnasium, cnfctl.envs
>>> env = gymnasium.make(ENV_ID, horizon=10)
>>> env.unwrapped.horizon
10
>>> env.close()

The environment truncates at its own ``horizon`` (a config value), so no ``TimeLimit`` wrapper
is registered; keyword arguments of ``gymnasium.make`` are keys of ``conf/env/dual_arm.yaml``
(or ``settings=``, an :class:`~cnfctl.schema.env.EnvSettings`).
PyBullet is imported lazily (only when an environment is created).
"""

from __future__ import annotations

import gymnasium

ENV_ID = "cnfctl/DualArmPegInHole-v0"

if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point="cnfctl.envs.dual_arm:DualArmPegInHoleEnv")

__all__ = ["ENV_ID"]
