"""Models saved by an older cnfctl: what loading them needs (docs/learning.md).

Committed models (results/) name their policy class by the module path it had when they were
saved (:data:`OLD_MODULES`): ``cnfctl.policies.CNFPolicy`` before the policies moved to
``cnfctl.learners``, ``cnfctl.learners.policies.CNFPolicy`` and ``cnfctl.learners.means.MeanPolicy``
before they moved to ``cnfctl.learners.policies.actor_critic`` and ``.means``. Settings a
model was saved without take their values of conf/ (:meth:`cnfctl.learners.policies.means.CNFSpec.
from_kwargs`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from cnfctl.learners.policies.actor_critic import CNFPolicy
from cnfctl.learners.policies.means import MeanPolicy

#: The modules that named the policy classes in models saved by an older cnfctl.
OLD_MODULES = ("cnfctl.policies", "cnfctl.learners.policies", "cnfctl.learners.means")


def custom_objects(model_zip: Path) -> dict[str, Any]:
    """What ``PPO.load`` / ``ARS.load`` must be given to load ``model_zip``: the policy class if
    the zip names it by the module path of an older cnfctl (:data:`OLD_MODULES`), else nothing. The
    class name is read from the zip's ``data`` without unpickling anything.
    """
    import base64
    import json
    import pickletools
    import zipfile

    with zipfile.ZipFile(model_zip) as z:
        data = json.loads(z.read("data"))
    serialized = (data.get("policy_class") or {}).get(":serialized:")
    if not serialized:
        return {}
    ops = pickletools.genops(base64.b64decode(serialized))
    strings = [arg for _, arg, _ in ops if isinstance(arg, str)]
    if len(strings) < 2 or strings[0] not in OLD_MODULES:
        return {}
    cls = {"CNFPolicy": CNFPolicy, "MeanPolicy": MeanPolicy}.get(strings[1])
    return {} if cls is None else {"policy_class": cls}
