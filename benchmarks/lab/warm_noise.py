"""Is the warm critic's gear-gap spread optimisation noise or data? Same clone (seed 2), same rollouts,
critic init / minibatch seeds 0..2; gaps on the hold-out states as in start_probe.py.
Throwaway of round 9 (docs/labbook/2026-12-16-round9-ensemble-start.md): python benchmarks/lab/warm_noise.py
[hydra overrides] [steps=N]; prints to stdout."""
import sys, json
import numpy as np, torch
sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[1]))  # benchmarks/
from hydra import compose, initialize_config_dir
from fleet_ray.train import CONF_DIR, to_run_config
from fleet_ray.fleet.run import initial_policy
from fleet_ray.agents.learner import MPOLearner
from fleet_ray.agents.networks import set_afterstate_features
from fleet_ray.env import OEMController
from fleet_ray.env.oem import SHIPPED, tuned_calibration
from fleet_ray.env.environment import PowertrainEnv, AFTERSTATE_INDEX, AFTERSTATE_OFFSET
from fleet_ray.routes.synthesis import synthesize_cycles
from fleet_ray.routes.scenarios import SUBURBAN
from fleet_ray.routes.cycles import load_cycle
from learning import HOLDOUT_SEED
import dataclasses
torch.set_num_threads(1)
extra = [s for s in sys.argv[1:] if "=" in s]
steps = int(next((s.split("=")[1] for s in extra if s.startswith("steps=")), 3000))
extra = [s for s in extra if not s.startswith("steps=")]
with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
    cfg = to_run_config(compose("config", overrides=["preset=quick", "ray=serial", "seed=2", *extra]))
start = initial_policy(cfg)
route = synthesize_cycles(load_cycle(SUBURBAN), 1, HOLDOUT_SEED)[0]
env = PowertrainEnv(route, cfg.env, randomize=False)
shipped, tuned = OEMController(cfg.env, SHIPPED), OEMController(cfg.env, tuned_calibration())
obs, _ = env.reset(seed=0); done = False; S, gs, gt = [], [], []
while not done:
    a = shipped.act(obs); S.append(obs.copy()); gs.append(a[1]); gt.append(tuned.act(obs)[1])
    obs, r, te, tr, _ = env.step(a); done = te or tr
S = torch.as_tensor(np.array(S), dtype=torch.float32); gs = np.array(gs); gt = np.array(gt)
for init in [int(x) for x in __import__("os").environ.get("INITS", "0 1 2").split()]:
    L = MPOLearner(env.observation_space, env.action_space,
                   dataclasses.replace(cfg.agent, tau_critic=0.05, min_replay_size=cfg.agent.retrace_steps), seed=100 + init)
    L.load_policy_weights(start.policy)
    for net in (L.critic, L.target_critic):
        set_afterstate_features(net, AFTERSTATE_INDEX, AFTERSTATE_OFFSET)
    L.observe_batch(start.experience)
    for k in range(0, steps, 100):
        L.update(num_batches=min(100, steps - k), policy_step=False)
    with torch.no_grad():
        mean, std, logits = L.policy(S)
        logp = torch.log_softmax(logits.double(), -1).numpy()
        q = torch.stack([L.critic(S, mean, torch.nn.functional.one_hot(torch.full((len(S),), k), 3).float()) for k in range(3)], -1).numpy()
    ok = logp[:, 2] > -50
    early = (gt == 2) & (gs == 1) & ok; bs = (gt == 1) & (gs == 1) & ok
    print(init, "early gap %.3f (pos %.2f)  bothstay gap %.3f (pos %.2f)  q %.2f" % (
        np.mean(q[early, 2] - q[early, 1]), np.mean(q[early, 2] > q[early, 1]),
        np.mean(q[bs, 2] - q[bs, 1]), np.mean(q[bs, 2] > q[bs, 1]), q[:, 1].mean()), flush=True)
