"""The configuration of PPO (``algo=ppo``, :mod:`cnfctl.learners.ppo.ppo`), checked: ``algo.*``
(the update, gSDE's noise, the value net) and ``train.n_envs``; a one-line
:class:`~cnfctl.errors.ConfigError` at the first problem.

Plain Python (no torch, no Stable-Baselines3): the registry
(:data:`cnfctl.learners.registry.ALGOS`) reaches :func:`validate` without importing the learner.
"""

from __future__ import annotations

from cnfctl.errors import is_int, is_number, require, require_choice
from cnfctl.learners.base import Config
from cnfctl.learners.policies.config import ACTIVATION_NAMES, CNF_KINDS, check_search_scale

__all__ = ["SDE_FEATURES", "SEARCHES", "validate"]

#: What gSDE's noise depends on (``algo.sde_features``): SB3's latent (the observation), or
#: the objects' relative position (:func:`cnfctl.learners.policies.actor_critic.relative_position`).
SDE_FEATURES = ("latent", "relative")

#: What PPO's update changes of a CNF mean (``algo.search``): every parameter, or every one but
#: the per-axis scale (fixed consensus gains ``K = diag(flow.axis_gains)``).
SEARCHES = ("all", "couplings")


def validate(cfg: Config) -> None:
    """Check ``algo.*`` of a PPO config and ``train.n_envs`` (one-line ConfigError)."""
    t, algo = cfg["train"], cfg["algo"]
    require(
        is_int(t["n_envs"]) and t["n_envs"] > 0,
        f"train.n_envs={t['n_envs']!r} must be a positive integer",
    )
    require(
        t["episodes_per_epoch"] % t["n_envs"] == 0,
        f"train.episodes_per_epoch={t['episodes_per_epoch']} must be a multiple of "
        f"train.n_envs={t['n_envs']} (every epoch holds whole episodes)",
    )
    require(
        is_number(algo["gamma"]) and 0 < algo["gamma"] <= 1,
        f"algo.gamma={algo['gamma']!r} must be in (0, 1]",
    )
    require(
        is_number(algo["gae_lambda"]) and 0 <= algo["gae_lambda"] <= 1,
        f"algo.gae_lambda={algo['gae_lambda']!r} must be in [0, 1]",
    )
    for key in ("clip_range", "learning_rate", "max_grad_norm"):
        require(is_number(algo[key]) and algo[key] > 0, f"algo.{key}={algo[key]!r} must be > 0")
    for key in ("ent_coef", "vf_coef"):
        require(is_number(algo[key]) and algo[key] >= 0, f"algo.{key}={algo[key]!r} must be >= 0")
    tkl = algo["target_kl"]
    require(
        tkl is None or (is_number(tkl) and tkl > 0),
        f"algo.target_kl={tkl!r} must be null (no early stop) or > 0",
    )
    require(
        is_number(algo["log_std_init"]),
        f"algo.log_std_init={algo['log_std_init']!r} must be a number",
    )
    require(
        is_int(algo["n_epochs"]) and algo["n_epochs"] > 0,
        f"algo.n_epochs={algo['n_epochs']!r} must be a positive integer",
    )
    _validate_sde(cfg)
    _validate_nets(cfg)
    _validate_search(cfg)


def _validate_search(cfg: Config) -> None:
    """``algo.search``: couplings keeps a CNF policy's per-axis scale fixed."""
    require_choice("algo.search", cfg["algo"]["search"], SEARCHES)
    check_search_scale(cfg, cfg["algo"]["search"])


def _validate_sde(cfg: Config) -> None:
    """The gSDE keys (``algo.use_sde`` and what shapes its noise)."""
    algo = cfg["algo"]
    require(
        isinstance(algo["use_sde"], bool), f"algo.use_sde={algo['use_sde']!r} must be true/false"
    )
    require(
        is_int(algo["sde_sample_freq"])
        and (algo["sde_sample_freq"] == -1 or algo["sde_sample_freq"] > 0),
        f"algo.sde_sample_freq={algo['sde_sample_freq']!r} must be -1 (once per rollout) or > 0",
    )
    require(
        algo["sde_features"] in SDE_FEATURES,
        f"algo.sde_features={algo['sde_features']!r} is unknown "
        f"(choose from: {', '.join(SDE_FEATURES)})",
    )
    require(
        algo["sde_features"] == "latent" or cfg["policy"]["kind"] in CNF_KINDS,
        f"algo.sde_features={algo['sde_features']!r} needs a CNF policy (policy.kind cnf_n or "
        f"cnf_ti, got {cfg['policy']['kind']!r}); the NN baseline has SB3's latent features",
    )
    require(
        is_number(algo["sde_feature_scale"]) and algo["sde_feature_scale"] > 0,
        f"algo.sde_feature_scale={algo['sde_feature_scale']!r} must be a positive length [m]",
    )
    require(
        is_number(algo["sde_white_std"]) and algo["sde_white_std"] >= 0,
        f"algo.sde_white_std={algo['sde_white_std']!r} must be a force std >= 0 [N]",
    )
    require(
        algo["use_sde"] or (algo["sde_features"] == "latent" and algo["sde_white_std"] == 0),
        f"algo.sde_features={algo['sde_features']!r} / algo.sde_white_std="
        f"{algo['sde_white_std']!r} shape gSDE's noise: they need algo.use_sde=true",
    )


def _validate_nets(cfg: Config) -> None:
    """Warm-up, minibatch and the value net."""
    algo = cfg["algo"]
    require(
        is_int(algo["policy_warmup_epochs"]) and algo["policy_warmup_epochs"] >= 0,
        f"algo.policy_warmup_epochs={algo['policy_warmup_epochs']!r} must be an integer >= 0",
    )
    require(
        is_int(algo["batch_size"]) and algo["batch_size"] >= 2,
        f"algo.batch_size={algo['batch_size']!r} must be an integer >= 2",
    )
    require(
        algo["value_activation"] in ACTIVATION_NAMES,
        f"algo.value_activation={algo['value_activation']!r} is unknown "
        f"(choose from: {', '.join(ACTIVATION_NAMES)})",
    )
    require(
        isinstance(algo["value_net"], list) and all(is_int(w) and w > 0 for w in algo["value_net"]),
        f"algo.value_net={algo['value_net']!r} must be a list of positive layer widths",
    )
    if cfg["policy"]["kind"] == "mlp":
        require(
            cfg["policy"].get("activation") == algo["value_activation"],
            f"policy.activation={cfg['policy'].get('activation')!r} must equal "
            f"algo.value_activation={algo['value_activation']!r} (SB3's MlpPolicy has one)",
        )
