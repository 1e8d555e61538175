# Exploration only: deterministic linear consensus with per-axis gains over 20 seeded episodes.
# Usage: .venv/bin/python results/learning_check/scripts/gain_scan.py KXY,KZ,C [KXY,KZ,C ...]
import sys, numpy as np
from cnfctl.envs.dual_arm import DualArmPegInHoleEnv
env = DualArmPegInHoleEnv()
def run(kxy, kz, c, seeds=range(20)):
    K = np.array([kxy, kxy, kz]); S=0; R=[]; sat=[]
    for s in seeds:
        o,_ = env.reset(seed=s); ret=0
        for t in range(250):
            ps, vs, pp, vp = o[0:3], o[3:6], o[6:9], o[9:12]
            e = ps - pp
            fs = -K*e - c*vs; fp = K*e - c*vp
            a = np.concatenate([fs, fp])
            if t < 60: sat.append(np.mean(np.abs(a) > 10))
            o, r, term, trunc, info = env.step(a); ret += r
        S += info['is_success']; R.append(ret)
    return S, np.mean(R), np.mean(sat)
for kxy, kz, c in [tuple(map(float, a.split(','))) for a in sys.argv[1:]]:
    S, R, sat = run(kxy, kz, c)
    print(f"k_xy {kxy:5.0f} k_z {kz:5.0f} c {c:4.0f}: {S:2d}/20 return {R:6.1f} saturated(first 60 steps) {sat:.2f}", flush=True)
