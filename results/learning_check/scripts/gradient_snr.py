# Exploration only (EXPLORATION.md, session 2): per-epoch policy-gradient estimate of a 3-parameter
# CNF-TI. Usage: [SQUASH=1] .venv/bin/python results/learning_check/scripts/gradient_snr.py white|hold SIGMA EPOCHS
"""Per-epoch policy-gradient estimate for a 3-parameter CNF-TI (phi(e) = diag(exp(a)) e) at a = 0.
g = (1/episodes) sum_t A_t grad_a log pi(a_t|s_t), A_t = MC return-to-go - mean over episodes at t.
Modes: white (per-step N(0, s^2)), hold (noise held for the episode), repeat-K."""
import sys, numpy as np, torch
from cnfctl.envs.dual_arm import DualArmPegInHoleEnv
torch.set_num_threads(1)
mode, sigma, epochs, eps_per = sys.argv[1], float(sys.argv[2]), int(sys.argv[3]), 20
gamma = float(sys.argv[4]) if len(sys.argv) > 4 else 1.0
k, c = 100.0, 10.0
import os; SQUASH = os.environ.get("SQUASH") == "1"
env = DualArmPegInHoleEnv()
rng = np.random.default_rng(0)
def mean(obs, a):  # obs (T, 12) torch; a (3,)
    ps, vs, pp, vp = obs[:, 0:3], obs[:, 3:6], obs[:, 6:9], obs[:, 9:12]
    e = ps - pp
    K = k * torch.exp(2 * a)
    u = torch.cat([-K * e - c * vs, K * e - c * vp], -1)
    return 10 * torch.tanh(u / 10) if SQUASH else u
gs = []
for ep in range(epochs):
    O, A, R = [], [], []
    for j in range(eps_per):
        o, _ = env.reset(seed=int(rng.integers(1 << 30)))
        held = rng.normal(0, sigma, 6)
        obs, acts, rews = [], [], []
        for t in range(250):
            mu = mean(torch.tensor(o[None], dtype=torch.float64), torch.zeros(3)).numpy()[0]
            n = held if mode == "hold" else rng.normal(0, sigma, 6)
            a = mu + n
            obs.append(o); acts.append(a)
            o, r, term, trunc, info = env.step(a); rews.append(r)
        O.append(obs); A.append(acts); R.append(rews)
    R = np.array(R)  # (E, T)
    G = np.zeros_like(R); run = np.zeros(eps_per)
    for t in range(249, -1, -1):
        run = R[:, t] + gamma * run; G[:, t] = run
    Adv = G - G.mean(0, keepdims=True)
    a = torch.zeros(3, dtype=torch.float64, requires_grad=True)
    obs = torch.tensor(np.array(O), dtype=torch.float64).reshape(-1, 12)
    act = torch.tensor(np.array(A), dtype=torch.float64).reshape(-1, 6)
    mu = mean(obs, a)
    logp = (-(act - mu) ** 2 / (2 * sigma ** 2)).sum(-1)
    loss = (torch.tensor(Adv.reshape(-1)) * logp).sum() / eps_per
    g, = torch.autograd.grad(loss, a)
    gs.append(g.numpy()); print(ep, g.numpy().round(1), "return", R.sum(1).mean().round(1), flush=True)
gs = np.array(gs)
print(mode, sigma, "mean", gs.mean(0).round(1), "std", gs.std(0).round(1), "SNR", (gs.mean(0) / gs.std(0)).round(2))
