# Exploration only (EXPLORATION.md, session 3): deterministic per-axis linear consensus, undiscounted and
# discounted returns over 20 seeded episodes. Usage: .venv/bin/python results/learning_check/scripts/discounted_gain_scan.py
import sys, numpy as np
from cnfctl.envs.dual_arm import DualArmPegInHoleEnv
env = DualArmPegInHoleEnv()
def run(kxy, kz, c, seeds=range(20)):
    K = np.array([kxy, kxy, kz]); S=0; R=[]; D={0.99:[], 0.999:[]}
    for s in seeds:
        o,_ = env.reset(seed=s); rs=[]
        for t in range(250):
            ps, vs, pp, vp = o[0:3], o[3:6], o[6:9], o[9:12]
            e = ps - pp
            a = np.concatenate([-K*e - c*vs, K*e - c*vp])
            o, r, term, trunc, info = env.step(a); rs.append(r)
        rs = np.array(rs); S += info['is_success']; R.append(rs.sum())
        for g in D: D[g].append((rs * g**np.arange(250)).sum())
    return S, np.mean(R), {g: np.mean(v) for g, v in D.items()}
for kxy, kz in [(100,100),(100,85),(100,70),(100,50),(130,100),(200,50)]:
    S, R, D = run(kxy, kz, 10.0)
    print(f"k_xy {kxy} k_z {kz}: {S}/20 return {R:.2f}  disc0.99 {D[0.99]:.2f}  disc0.999 {D[0.999]:.2f}", flush=True)
