"""The learners' settings (``algo.*``; docs/learning.md): PPO, and the parameter-space searches
ARS and CMA-ES with what they share; the schemas that conf/algo/ fills. Each checks its fields
alone, then, in ``check_with``, against the rest of the training config (the policy it trains,
the epoch it fills)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from cnfctl.errors import require
from cnfctl.schema.fields import (
    Settings,
    at_least,
    boolean,
    choice,
    in_range,
    list_of_positive_ints,
    non_negative,
    number,
    optional,
    positive,
    positive_int,
    setting,
)
from cnfctl.schema.policy import ACTIVATION_NAMES, CNF_KINDS

if TYPE_CHECKING:
    from cnfctl.schema.train import TrainConfig

__all__ = [
    "FITNESS",
    "SDE_FEATURES",
    "SEARCHES",
    "SELECTIONS",
    "STARTS",
    "VALIDATION_STARTS",
    "ARSSettings",
    "CMASettings",
    "PPOSettings",
    "SearchSettings",
    "check_search_scale",
]

#: What gSDE's noise depends on (``algo.sde_features``): SB3's latent (the observation), or
#: the objects' relative position (:func:`cnfctl.learners.policies.actor_critic.relative_position`).
SDE_FEATURES = ("latent", "relative")
#: ``algo.search``: every parameter of the mean, only the flow's output layers (searches), or
#: every parameter but the per-axis scale (fixed consensus gains ``K = diag(flow.axis_gains)``).
SEARCHES = ("all", "heads", "couplings")
#: ``algo.starts``: each direction's + and − candidate from one start state of its own
#: (``paired``; ``stratified``: those starts cover the cells of the start square,
#: :mod:`cnfctl.learners.search.strata`), or every candidate of an update from the same starts.
STARTS = ("paired", "shared", "stratified")
#: ``algo.validation_starts``: seeded, stratified over the start square, or half of them from
#: the widest lateral gaps (:mod:`cnfctl.learners.search.strata`).
VALIDATION_STARTS = ("uniform", "stratified", "wide")
#: ``algo.select``: report the final parameters, or the best on validation starts.
SELECTIONS = ("last", "best")
#: ``algo.fitness`` of ARS: the update (L1) on the candidates' returns, or on their ranks.
FITNESS = ("returns", "rank")


def check_search_scale(cfg: TrainConfig, search: str) -> None:
    """The policy side of ``algo.search`` (every learner's): a value other than ``all`` names
    parts of the flow, and ``couplings`` (every parameter but the per-axis scale) needs that
    scale."""
    require(
        search == "all" or cfg.policy.kind != "mlp",
        f"algo.search={search} needs a CNF policy (it names parts of the flow)",
    )
    require(
        search != "couplings" or cfg.flow.axis_scale is True,
        "algo.search=couplings keeps the per-axis scale fixed: it needs flow.axis_scale=true "
        "(without the scale every parameter is a coupling's: use algo.search=all)",
    )


def _gamma(v: Any) -> str | None:
    return in_range(0, 1, open_lo=True)(v)


def _above_zero(v: Any) -> str | None:
    return None if positive(v) is None else "must be > 0"


def _sample_freq(v: Any) -> str | None:
    ok = isinstance(v, int) and not isinstance(v, bool) and (v == -1 or v > 0)
    return None if ok else "must be -1 (once per rollout) or > 0"


@dataclass(eq=False)
class PPOSettings(Settings):
    """PPO (docs/learning.md): the update, gSDE's noise, the value net."""

    name: str = setting("the learner (conf/algo/NAME.yaml)")
    gamma: float = setting("discount", "", _gamma)
    gae_lambda: float = setting("GAE's λ", "", in_range(0, 1))
    clip_range: float = setting("PPO's clip ε", "", _above_zero)
    n_epochs: int = setting("optimization epochs over each rollout", "", positive_int)
    batch_size: int = setting("minibatch", "steps", at_least(2))
    learning_rate: float = setting("Adam's step size", "", _above_zero)
    normalize_advantage: bool = setting("centre and scale the advantages", "", boolean)
    ent_coef: float = setting("entropy bonus", "", lambda v: non_negative(v) and "must be >= 0")
    vf_coef: float = setting("value loss weight", "", lambda v: non_negative(v) and "must be >= 0")
    max_grad_norm: float = setting("gradient clipping", "", _above_zero)
    target_kl: float | None = setting(
        "stop an update early once approx-KL > 1.5 × this",
        "",
        optional(_above_zero, "no early stop"),
    )
    log_std_init: float = setting(
        "the log-std at the start", "", lambda v: number(v) and "must be a number"
    )
    value_net: list[int] = setting("value function MLP widths", "", list_of_positive_ints)
    value_activation: str = setting("value function activation", "", choice(*ACTIVATION_NAMES))
    horizon_is_terminal: bool = setting("the horizon ends an episode as terminal", "", boolean)
    use_sde: bool = setting(
        "gSDE: noise held per sample_freq steps", "", lambda v: boolean(v) and "must be true/false"
    )
    sde_sample_freq: int = setting(
        "steps per gSDE noise matrix; -1 = per rollout", "steps", _sample_freq
    )
    sde_full_std: bool = setting("one std per (feature, action) pair", "", boolean)
    sde_features: str = setting("what gSDE's noise depends on", "", choice(*SDE_FEATURES))
    sde_feature_scale: float = setting(
        "error at which relative noise has std exp(log_std)",
        "m",
        lambda v: positive(v) and "must be a positive length [m]",
    )
    sde_white_std: float = setting(
        "white per-step noise added to gSDE's",
        "N",
        lambda v: non_negative(v) and "must be a force std >= 0 [N]",
    )
    policy_warmup_epochs: int = setting("epochs that train the value net alone", "", at_least(0))
    search: str = setting("what the update changes of a CNF mean", "", choice("all", "couplings"))

    def check_with(self, cfg: TrainConfig) -> None:
        """``train.n_envs`` fills whole epochs; gSDE's options need gSDE; one NN activation."""
        t = cfg.train
        wrong = positive_int(t.n_envs)
        require(not wrong, f"train.n_envs={t.n_envs!r} {wrong}")
        require(
            t.episodes_per_epoch % t.n_envs == 0,
            f"train.episodes_per_epoch={t.episodes_per_epoch} must be a multiple of "
            f"train.n_envs={t.n_envs} (every epoch holds whole episodes)",
        )
        require(
            self.sde_features == "latent" or cfg.policy.kind in CNF_KINDS,
            f"algo.sde_features={self.sde_features!r} needs a CNF policy (policy.kind cnf_n or "
            f"cnf_ti, got {cfg.policy.kind!r}); the NN baseline has SB3's latent features",
        )
        require(
            self.use_sde or (self.sde_features == "latent" and self.sde_white_std == 0),
            f"algo.sde_features={self.sde_features!r} / algo.sde_white_std="
            f"{self.sde_white_std!r} shape gSDE's noise: they need algo.use_sde=true",
        )
        if cfg.policy.kind == "mlp":
            require(
                cfg.policy.activation == self.value_activation,
                f"policy.activation={cfg.policy.activation!r} must equal "
                f"algo.value_activation={self.value_activation!r} (SB3's MlpPolicy has one)",
            )
        check_search_scale(cfg, self.search)


@dataclass(eq=False)
class SearchSettings(Settings):
    """What the parameter-space searches share (ARS, CMA-ES; docs/learning.md)."""

    name: str = setting("the learner (conf/algo/NAME.yaml)")
    n_delta: int = setting("directions per update (2 n_delta candidates)", "", positive_int)
    delta_std: float = setting("perturbation std per parameter", "", _above_zero)
    episodes_per_direction: int = setting("episodes per candidate per update", "", positive_int)
    starts: str = setting("the candidates' start states", "", choice(*STARTS))
    normalize_observations: bool = setting(
        "running observation statistics (policy=nn only)",
        "",
        lambda v: boolean(v) and "must be true/false",
    )
    search: str = setting("what is searched of the mean", "", choice(*SEARCHES))
    select: str = setting(
        "report the last or the best validated parameters", "", choice(*SELECTIONS)
    )
    validation_starts: str = setting("the validation starts", "", choice(*VALIDATION_STARTS))
    select_epochs: int = setting("the last epochs that validate snapshots", "epochs", positive_int)
    snapshot_every: int = setting("epochs between validated snapshots", "epochs", positive_int)

    def episodes_per_update(self) -> int:
        """``2 n_delta × episodes_per_direction``: the episodes of one update."""
        return 2 * self.n_delta * self.episodes_per_direction

    def validation_epochs(self) -> int:
        """The last epochs that validate snapshots (``select_epochs`` with ``select=best``)."""
        return self.select_epochs if self.select == "best" else 0

    def check_with(self, cfg: TrainConfig) -> None:
        """Snapshots fit the budget, what is searched exists, whole updates per epoch."""
        epochs, n_val = cfg.train.epochs, self.validation_epochs()
        require(
            n_val == 0 or n_val * self.snapshot_every <= epochs - n_val,
            f"algo.select_epochs={self.select_epochs} snapshots every algo.snapshot_every="
            f"{self.snapshot_every} epochs do not fit in the {epochs - n_val} training epochs of "
            f"train.epochs={epochs}",
        )
        check_search_scale(cfg, self.search)
        require(
            not self.normalize_observations or cfg.policy.kind == "mlp",
            "algo.normalize_observations=true needs policy=nn: the CNF controllers act on the "
            "physical positions and velocities",
        )
        per_epoch, per_update = cfg.train.episodes_per_epoch, self.episodes_per_update()
        require(
            per_epoch % per_update == 0,
            f"algo.n_delta={self.n_delta} x algo.episodes_per_direction="
            f"{self.episodes_per_direction} gives {per_update} episodes per update (+ and - of "
            f"each direction), which must divide train.episodes_per_epoch={per_epoch} (every "
            "epoch holds whole updates)",
        )


def _fraction(of: str) -> Any:
    def check(v: Any) -> str | None:
        ok = in_range(0, 1, open_lo=True)(v) is None
        return None if ok else f"must be a fraction in (0, 1] of algo.{of} (1 = constant)"

    return check


@dataclass(eq=False)
class ARSSettings(SearchSettings):
    """Augmented random search, V1-t (docs/learning.md)."""

    n_top: int = setting("best directions that make the step", "", positive_int)
    learning_rate: float = setting("step size α (scaled by 1 / (n_top σ_R))", "", _above_zero)
    lr_final: float = setting("α decays linearly to lr_final × α", "", _fraction("learning_rate"))
    delta_std_final: float = setting("the same for delta_std", "", _fraction("delta_std"))
    fitness: str = setting("the update on returns or on ranks", "", choice(*FITNESS))
    warm_start_epochs: int = setting(
        "epochs searching the per-axis scale first", "epochs", at_least(0)
    )

    def check_with(self, cfg: TrainConfig) -> None:
        require(
            self.n_top <= self.n_delta,
            f"algo.n_top={self.n_top} must not exceed algo.n_delta={self.n_delta}",
        )
        warm = self.warm_start_epochs
        require(
            warm == 0 or (cfg.policy.kind != "mlp" and cfg.flow.axis_scale),
            f"algo.warm_start_epochs={warm} searches the flow's per-axis scale first: it needs a "
            "CNF policy with flow.axis_scale=true",
        )
        require(
            warm == 0 or self.search != "couplings",
            f"algo.warm_start_epochs={warm} searches the per-axis scale, which "
            "algo.search=couplings keeps fixed: use one of the two",
        )
        super().check_with(cfg)


@dataclass(eq=False)
class CMASettings(SearchSettings):
    """CMA-ES through ``cma``'s ask/tell (docs/learning.md)."""

    diagonal: bool = setting(
        "separable CMA-ES (per-parameter variances)",
        "",
        lambda v: boolean(v) and "must be true/false",
    )
