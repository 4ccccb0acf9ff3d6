"""Throwaway: run benchmarks/learning.py with the starting critic warmed up under another seed.
usage: python benchmarks/lab/mix_start.py WARM_SEED <learning.py args>  (pass bc_cache_dir=... to keep the
cache apart). Round 9: docs/labbook/2026-12-16-round9-ensemble-start.md."""
import sys
import fleet_ray.agents.bc as bc
WARM_SEED = int(sys.argv.pop(1))
_orig = bc.warm_critic
def _patched(weights, cfg, make_env, seed, *a, **k):
    print(f"warm_critic: seed {seed} -> {WARM_SEED}", file=sys.stderr, flush=True)
    return _orig(weights, cfg, make_env, WARM_SEED, *a, **k)
bc.warm_critic = _patched
sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[1]))  # benchmarks/
import learning
learning.main()
