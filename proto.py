import numpy as np, hyperik_pin as hk
from hyperik_pin.simulation import run_scenario
sc = hk.load_scenario("configs/prototype5.yaml")
r = run_scenario(sc, "exact", activation_projector="weighted")
e = r.ee_error; k = int(np.argmax(e))
print("max %.3f at t=%.2f" % (e[k], r.t[k]), "q", np.round(r.q[k], 3), "lim", r.joint_upper, "clr", np.round(r.clearance[k], 3), "target", r.ee_target[k][[0,2]], "tip", np.round(r.ee_position[k][[0,2]] if hasattr(r,'ee_position') else r.tip[k], 3) if False else "")
for t in [5, 10, 15, 20, 25, 30, 35, 40, 45, 50, 55, 60, 70, 80]:
    j = min(int(t / r.dt), len(e)-1)
    print(t, "err %.3f" % e[j], "q", np.round(r.q[j], 2), "clr", np.round(r.clearance[j], 3))
