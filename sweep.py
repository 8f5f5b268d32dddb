import sys, json, numpy as np
import hyperik_pin as hk
from hyperik_pin.simulation import run_scenario
sc = hk.load_scenario("configs/prototype5.yaml")
variants = json.loads(sys.argv[1])
for v in variants:
    method = v.pop("method", "exact")
    r = run_scenario(sc, method, **v)
    s = r.summary()
    print(method, v, "max %.3f final %.4f" % (s["ee_error_max_m"], s["ee_error_final_m"]),
          {k: round(x, 3) for k, x in s["clearance_min_m"].items()}, "viol", s["joint_limit_violation_max_rad"],
          "scaled", s["scaled_steps"], "inf", s["clearance_infeasible_steps"], flush=True)
