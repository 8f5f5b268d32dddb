import numpy as np, hyperik_pin as hk
sc = hk.load_scenario("configs/torus13.yaml")
c = sc.controller("exact")
q = sc.q0.copy()
for k in range(130):
    t = k * sc.dt
    qd, r = c.step(q, t)
    if k >= 95 and k % 3 == 0:
        pl = r.solution.levels
        print(round(t,2), "err %.5f" % r.ee_error, "clr", np.round(r.clearance[:1], 4), "alpha", np.round(r.obstacle_activation[:1], 4),
              [(l.name, l.rows, l.rank, l.status, "%.2e" % l.residual) for l in pl[1:]], "sat", np.flatnonzero(r.solution.saturated))
    q = c.integrate(q, qd)
