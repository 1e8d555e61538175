# Exploration only (EXPLORATION.md run J): PPO with target_kl=0.01. Usage: .venv/bin/python
# results/learning_check/scripts/target_kl_run.py train policy=cnf_ti algo.learning_rate=1e-3 ...
import sys
import cnfctl.train as T
orig = T.ppo_kwargs
def kw(cfg):
    d = orig(cfg); d["target_kl"] = 0.01; return d
T.ppo_kwargs = kw
from cnfctl.cli import app
app(sys.argv[1:])
