import numpy as np, hyperik_pin as hk, sys
from hyperik_pin.simulation import run_scenario
sc = hk.load_scenario(sys.argv[1])
r = run_scenario(sc, "exact")
e = r.ee_error
k = int(np.argmax(e > 0.005)) if (e > 0.005).any() else None
print("first >5mm at", r.t[k] if k is not None else None)
if k is not None:
    for j in range(max(0, k-30), min(len(e), k+60), 10):
        print(round(r.t[j], 2), round(e[j], 4), np.round(r.clearance[j], 3), np.round(r.q[j], 2), r.level_status[j])
