"""Greedy vs stochastic vs sampled-gear-at-mean-torque on the hold-out route, one vehicle learning.

Throwaway probe of round 8 (docs/labbook/2026-12-16-round8-group-value.md). Usage, from anywhere:
python benchmarks/lab/greedy_probe.py SEED ROUTES [hydra overrides]; writes
benchmarks/results/group_value/greedy_probe_s<SEED>.json."""
import sys, json
BENCHMARKS = __import__('pathlib').Path(__file__).resolve().parents[1]
sys.path.insert(0, str(BENCHMARKS))
import numpy as np, torch
import learning as L
from hydra import compose, initialize_config_dir
from fleet_ray.train import to_run_config
from fleet_ray.env import evaluate
from fleet_ray.fleet.vehicle import Vehicle
from fleet_ray.fleet.run import initial_policy

seed = int(sys.argv[1]); routes = int(sys.argv[2]); extra = sys.argv[3:]
with initialize_config_dir(config_dir=L.CONF_DIR, version_base="1.3"):
    cfg = to_run_config(compose("config", overrides=["preset=quick", "scenario=s2_suburban", "ray=serial", "algo=individual",
                                                     f"seed={seed}", "fleet.size=1", f"fleet.num_routes={routes}", *extra]))
torch.set_num_threads(1)
eval_route = L.synthesize_cycles(L.load_cycle(L.SUBURBAN), 1, L.HOLDOUT_SEED)[0]
start = initial_policy(cfg)
v = Vehicle(0, cfg, start, None)
v.scenario.eval_route = eval_route
lrn = v.learner

def act_mode(mode, rng):
    def f(o):
        with torch.inference_mode():
            mean, std, logits = lrn.actor(torch.as_tensor(o, dtype=torch.float32).reshape(1, -1))
        mean, std, logits = mean[0].numpy(), std[0].numpy(), logits[0].numpy().astype(np.float64)
        p = np.exp(logits - logits.max()); p /= p.sum()
        a_c = np.clip(mean if mode != 'stoch' else mean + std * rng.standard_normal(mean.shape), -1, 1)
        k = int(np.argmax(p)) if mode == 'greedy' else int(min(np.searchsorted(np.cumsum(p), rng.random()), p.size - 1))
        return lrn.spec.to_env(a_c.astype(np.float32), k)
    return f

out = []
for r in range(routes):
    v.start_route(None)
    while not v.run_segment(None).route_done:
        pass
    v.finish_route(None, -1)
    if r % 2 == 1 or r == routes - 1:
        row = {"route": r}
        for mode in ("greedy", "stoch", "gear_sampled"):
            es = [evaluate(act_mode(mode, np.random.default_rng(100 + i)), eval_route, cfg.env) for i in range(1 if mode == 'greedy' else 3)]
            row[mode] = {m: float(np.mean([e[m] for e in es])) for m in L.METRICS}
        out.append(row)
        print(r, ' | '.join('%s %.4f %.2f %.3f %.2f' % (m, row[m]['reward_per_step'], row[m]['mpg'], row[m]['accel_rmse'], row[m]['shifts_per_km']) for m in ("greedy", "stoch", "gear_sampled")), flush=True)
json.dump(out, open(BENCHMARKS / 'results' / 'group_value' / f'greedy_probe_s{seed}.json', 'w'))
