"""PPO's policy-gradient estimate at a start, and its signal-to-noise ratio (docs/learning.md,
"Why white-noise PPO stays at its prior"). The committed measurement:
results/learning_check/ppo_snr/.

    nice python scripts/ppo_gradient_snr.py OUT_DIR [--epochs 8] [--fd-epochs 2] [--only NAME]

At the recipe's start, consensus gains K = diag(1000, 1000, 150) (``flow.axis_gains``), with PPO's
settings (conf/algo/ppo.yaml) and the real environment, it collects ``--epochs`` epochs of
``train.episodes_per_epoch`` episodes, reset as in training (cnfctl/learners/epochs.py), with the
policy never updated, and estimates from each epoch the likelihood-ratio gradient of the mean's
parameters ``w`` that PPO's first update follows (its full-batch gradient × the horizon):

    g = (1/E) Σ_{e,t} A_{e,t} ∇_w log π(a_{e,t} | s_{e,t})

with ``A`` either ``rtg`` — the undiscounted return-to-go minus its mean over the epoch's episodes
at the same step (the measurement of results/learning_check/EXPLORATION.md, session 2) — or
``gae``, PPO's own advantages (its γ, λ and its critic, untrained). The true slope of the mean
return of the same stochastic policy along a direction ``d``: a central difference at ``w ± ε d``
with common random numbers (the same starts and the same noise draws for both).

Two parametrizations (``PARAMETRIZATIONS``): ``axis``, the per-axis-scale flow alone
(``flow.layers=0``, 3 parameters; ``d`` = each log-scale a_x, a_y, a_z), and ``couplings``, the
paper's 2 × 16 CNF-TI couplings with the scale fixed, at the start of the recipe's ARS run ``RUN``
(``d`` = Δ = w_trained − w_start). Each under the exploration settings of ``EXPLORATION``.
Writes ``gradients.csv`` (one row per epoch) and ``slopes.csv`` to OUT_DIR; ``--summary``
writes ``summary.md`` from them.
"""

from __future__ import annotations

import argparse
import csv
import math
from pathlib import Path

import numpy as np
import torch

from cnfctl.config import completed, compose
from cnfctl.learners import registry
from cnfctl.learners.loop import make_vec_env
from cnfctl.learners.ppo import ppo
from cnfctl.learners.search import ars
from cnfctl.runs import RunFolder
from cnfctl.schema import TrainConfig, parse

GAINS = "flow.axis_gains=[1000,1000,150]"
PARAMETRIZATIONS = {
    "axis": ["flow.layers=0", "flow.axis_scale=true", GAINS],
    "couplings": ["flow.axis_scale=true", GAINS, "algo.search=couplings"],
}
EXPLORATION = {  # name: overrides (σ = e^{algo.log_std_init} N; squashed: 10 tanh(u / 10))
    "white_1": [],
    "white_1_squashed": ["controller.saturation=10"],
    "white_0.37": ["algo.log_std_init=-1"],
    "white_2.7": ["algo.log_std_init=1"],
    "white_2.7_squashed": ["algo.log_std_init=1", "controller.saturation=10"],
    "gains": ["exploration=gains"],
}
RUN = Path("results/runs/cnf_ti_fixed_kz150_ars/seed0")  # the recipe's search, seed 0
EPS = {"axis": 0.05, "couplings": 0.1}  # finite-difference steps: in a; in units of Δ


def returns_to_go_advantage(rewards: np.ndarray) -> np.ndarray:
    """``A_{t,e} = G_{t,e} − mean_e G_{t,e}``, ``G`` the undiscounted return-to-go of episode e
    (``rewards`` (T, E), one whole episode per column).

    >>> returns_to_go_advantage(np.array([[1.0, 3.0], [1.0, 1.0]]))
    array([[-1.,  1.],
           [ 0.,  0.]])
    """
    g = np.cumsum(rewards[::-1], axis=0)[::-1]
    return g - g.mean(axis=1, keepdims=True)


def score_gradient(
    log_prob: torch.Tensor, advantages: np.ndarray, params: list[torch.Tensor]
) -> np.ndarray:
    """``(1/E) Σ_{t,e} A_{t,e} ∇ log π`` over ``params`` (flattened); ``log_prob``, ``advantages``
    (T, E)."""
    adv = torch.as_tensor(advantages, dtype=log_prob.dtype)
    loss = (adv * log_prob).sum() / log_prob.shape[1]
    grads = torch.autograd.grad(loss, params, retain_graph=True)
    return torch.cat([g.flatten() for g in grads]).numpy()


def config(overrides: list[str]) -> TrainConfig:
    """The typed training config of ``overrides`` on the paper's setting (PPO), checked as
    training does."""
    return parse(compose("train", ["+experiment=paper", *overrides]))


def rollout(model, vec_env, cfg: TrainConfig, epoch: int, noise_seed: int | None = None):
    """Epoch ``epoch``'s rollout (training's starts) into ``model.rollout_buffer``, no update;
    ``noise_seed``: reseed torch first (common random numbers)."""
    if noise_seed is not None:
        torch.manual_seed(noise_seed)
    ppo._reset_for_epoch(model, vec_env, cfg.seed, epoch)
    _, callback = model._setup_learn(model.n_steps * vec_env.num_envs, None, False)
    model.collect_rollouts(vec_env, callback, model.rollout_buffer, model.n_steps)
    return model.rollout_buffer


def estimates(model, buffer, params: list[torch.Tensor]) -> dict[str, np.ndarray]:
    """The epoch's gradient estimate over ``params`` with each advantage (``rtg``, ``gae``)."""
    T, E = buffer.rewards.shape
    obs = torch.as_tensor(buffer.observations.reshape(T * E, -1))
    act = torch.as_tensor(buffer.actions.reshape(T * E, -1))
    _, log_prob, _ = model.policy.evaluate_actions(obs, act)
    log_prob = log_prob.reshape(T, E)
    return {
        "rtg": score_gradient(log_prob, returns_to_go_advantage(buffer.rewards), params),
        "gae": score_gradient(log_prob, buffer.advantages, params),
    }


def mean_return(model, vec_env, cfg: TrainConfig, epochs: int) -> np.ndarray:
    """Episode returns of the stochastic policy over epochs 1..``epochs`` (fixed noise seeds)."""
    return np.concatenate(
        [rollout(model, vec_env, cfg, e, noise_seed=e).rewards.sum(0) for e in range(1, epochs + 1)]
    )


def slope(model, vec_env, cfg, w0: torch.Tensor, d: torch.Tensor, eps: float, epochs: int):
    """Central difference of the mean return along ``d`` at ``w0`` (``w`` = the flattened
    searched parameters), common random numbers: (mean, standard error) over the episodes."""
    sides = []
    for sign in (1.0, -1.0):
        set_vector(model, w0 + sign * eps * d)
        sides.append(mean_return(model, vec_env, cfg, epochs))
    set_vector(model, w0)
    diff = (sides[0] - sides[1]) / (2 * eps)
    return float(diff.mean()), float(diff.std(ddof=1) / math.sqrt(len(diff)))


def searched(model) -> list[torch.nn.Parameter]:
    """The mean's parameters PPO updates (with ``algo.search=couplings``: not the scale)."""
    return [p for p in model.policy.action_net.parameters() if p.requires_grad]


def set_vector(model, w: torch.Tensor) -> None:
    torch.nn.utils.vector_to_parameters(w, searched(model))


def axis_directions(model) -> tuple[torch.Tensor, list[torch.Tensor], np.ndarray]:
    """``raw`` at the start, the directions in ``raw`` that move one log-scale ``a_i`` by one,
    and ``da/draw`` (``a = b tanh(raw / b)``; cnfctl/core/axis_scale.py)."""
    flow = model.policy.action_net.flow
    a, b = flow.log_scale.detach(), flow.bound
    da_draw = (1 - (a / b) ** 2).numpy()
    return flow.raw.detach().clone(), [torch.eye(3)[i] / da_draw[i] for i in range(3)], da_draw


def ars_delta(model) -> torch.Tensor:
    """Δ = w_trained − w_start of ``RUN`` on the PPO policy's searched parameters; the policy is
    set to w_start. w_start is rebuilt as the ARS run began (its config, its seed)."""
    run_cfg = parse(completed(RunFolder(RUN).read_config()))
    start = ars.LEARNER.build(run_cfg, model.env).policy.mean.state_dict()
    trained = registry.load_policy(RunFolder(RUN).model, "ars").policy.mean.state_dict()
    names = [n for n, p in model.policy.action_net.named_parameters() if p.requires_grad]
    model.policy.action_net.load_state_dict(start)
    return torch.cat([(trained[n] - start[n]).flatten() for n in names])


def measure(param: str, explore: str, epochs: int, fd_epochs: int):
    """Rows of gradients.csv and slopes.csv for one parametrization and exploration setting."""
    cfg = config(PARAMETRIZATIONS[param] + EXPLORATION[explore])
    torch.set_num_threads(1)
    vec_env = make_vec_env(cfg)
    model = ppo.build_model(cfg, vec_env)
    if param == "axis":
        w0, dirs, da_draw = axis_directions(model)
        names = ["a_x", "a_y", "a_z"]
    else:
        delta = ars_delta(model)
        w0 = torch.nn.utils.parameters_to_vector(searched(model)).detach().clone()
        dirs, names = [delta], ["delta"]
    grads, slopes = [], []
    for epoch in range(1, epochs + 1):
        buffer = rollout(model, vec_env, cfg, epoch)
        ret = float(buffer.rewards.sum(0).mean())
        for adv, g in estimates(model, buffer, searched(model)).items():
            if param == "axis":
                comps = g / da_draw  # ∂/∂a
            else:
                comps = [g @ delta.numpy(), float(np.linalg.norm(g))]
            grads.append([param, explore, adv, epoch, ret, *comps])
    for name, d in zip(names, dirs, strict=True):
        mean, sem = slope(model, vec_env, cfg, w0, d, EPS[param], fd_epochs)
        slopes.append([param, explore, name, EPS[param], fd_epochs * 20, mean, sem])
    vec_env.close()
    return grads, slopes


def summary(out: Path) -> str:
    """``summary.md`` of OUT_DIR's CSVs: per parametrization, exploration, direction and
    advantage, the finite-difference slope (the true one) and the per-epoch estimates' mean and
    standard deviation along it; SNR = slope / standard deviation (one epoch's estimate)."""
    import statistics

    with (out / "gradients.csv").open() as f:
        grads = list(csv.DictReader(f))
    with (out / "slopes.csv").open() as f:
        slopes = list(csv.DictReader(f))
    lines = [
        "| flow | exploration | direction | slope ± s.e. (finite difference) | advantage "
        "| one epoch's estimate: mean, s.d. | SNR = slope / s.d. |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for s in slopes:
        col = "g1" if s["param"] == "couplings" else f"g{'xyz'.index(s['direction'][-1]) + 1}"
        for adv in ("rtg", "gae"):
            x = [
                float(g[col])
                for g in grads
                if (g["param"], g["exploration"], g["advantage"])
                == (s["param"], s["exploration"], adv)
            ]
            if len(x) < 2:
                continue
            mean, sd = statistics.mean(x), statistics.stdev(x)
            lines.append(
                f"| {s['param']} | {s['exploration']} | {s['direction']} "
                f"| {float(s['slope']):.3g} ± {float(s['slope_sem']):.2g} | {adv} "
                f"| {mean:.3g}, {sd:.3g} | {float(s['slope']) / sd:.1e} |"
            )
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("--epochs", type=int, default=8)
    parser.add_argument("--fd-epochs", type=int, default=2)
    parser.add_argument("--only", nargs="*", default=None, help="param:exploration names")
    parser.add_argument("--summary", action="store_true", help="only write OUT_DIR/summary.md")
    args = parser.parse_args()
    if args.summary:
        (args.out / "summary.md").write_text(summary(args.out))
        return
    args.out.mkdir(parents=True, exist_ok=True)
    g_head = ["param", "exploration", "advantage", "epoch", "return_mean", "g1", "g2", "g3"]
    s_head = ["param", "exploration", "direction", "eps", "episodes", "slope", "slope_sem"]
    with (
        (args.out / "gradients.csv").open("w", newline="") as gf,
        (args.out / "slopes.csv").open("w", newline="") as sf,
    ):
        gw, sw = csv.writer(gf), csv.writer(sf)
        gw.writerow(g_head)
        sw.writerow(s_head)
        for param in PARAMETRIZATIONS:
            for explore in EXPLORATION:
                if args.only and f"{param}:{explore}" not in args.only:
                    continue
                grads, slopes = measure(param, explore, args.epochs, args.fd_epochs)
                gw.writerows(row + [""] * (len(g_head) - len(row)) for row in grads)
                sw.writerows(slopes)
                gf.flush()
                sf.flush()
                print(param, explore, slopes, flush=True)


if __name__ == "__main__":
    main()
