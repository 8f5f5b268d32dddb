import numpy as np, hyperik_pin as hk
from scipy.optimize import minimize
sc = hk.load_scenario("configs/prototype5.yaml")
L = 0.5; lim = np.array([0.9, 1.3, 0.95, 1.1, 1.3])
c = np.array([0.75, 0.4]); R = 0.225; rad = 0.01; ceil = 2.3
def pts(q):
    a = np.cumsum(q); p = [np.zeros(2)]
    for ai in a: p.append(p[-1] + L*np.array([np.cos(ai), np.sin(ai)]))
    return np.array(p)
def seg_d(a, b):
    v = b - a; t = np.clip((c - a) @ v / (v @ v), 0, 1); return np.linalg.norm(a + t*v - c)
def cons(q):
    p = pts(q); return np.concatenate([[seg_d(p[i], p[i+1]) - R - rad for i in range(5)], ceil - rad - p[1:, 1]])
# check FK convention against the library
kin = hk.Kinematics(sc.robot); kin.update(sc.q0); print("lib tip", kin.tip_position[[0,2]], "mine", pts(sc.q0)[-1])
rng = np.random.default_rng(0)
worst = (0, None)
for t in np.arange(0, 60.01, 0.5):
    tgt = sc.target(t)[0][[0, 2]]
    best = 1e9
    for s in range(60):
        q0 = rng.uniform(-lim, lim)
        res = minimize(lambda q: np.sum((pts(q)[-1]-tgt)**2), q0, method="SLSQP", bounds=[(-l, l) for l in lim],
                       constraints=[{"type": "ineq", "fun": cons}], options={"maxiter": 300, "ftol": 1e-12})
        if np.all(cons(res.x) >= -1e-7) and np.all(np.abs(res.x) <= lim + 1e-9):
            best = min(best, np.linalg.norm(pts(res.x)[-1]-tgt))
    if best > 0.01: print("t=%.1f target %s bound %.4f" % (t, np.round(tgt, 3), best), flush=True)
    if best > worst[0]: worst = (best, t)
print("worst static bound", worst)
