"""Learning tests that can fail: MPO must clearly improve greedy return on Pendulum-v1 (continuous)
and CartPole-v1 (discrete) within a CI-sized budget. A learner with a broken E-step, M-step or
critic stays at its starting return (Pendulum about -1200, CartPole about 10)."""
import gymnasium as gym
import pytest

from fleet_ray.agents import MPOConfig, MPOLearner


def greedy_return(learner: MPOLearner, env_id: str, episodes: int = 5) -> float:
    env = gym.make(env_id)
    total = 0.0
    for i in range(episodes):
        obs, _ = env.reset(seed=1000 + i)
        done = False
        while not done:
            obs, r, term, trunc, _ = env.step(learner.act(obs, greedy=True)[0])
            total += r
            done = term or trunc
    return total / episodes


def train(env_id: str, steps: int, every: int, seed: int = 0, **kw) -> tuple[float, float]:
    """Greedy return before and after `steps` environment steps with an update every `every` steps
    (also run by benchmarks/dtype_learning.py, over seeds and sample-pass dtypes)."""
    env = gym.make(env_id)
    cfg = MPOConfig(**{**dict(hidden_sizes=[64, 64], batch_size=240, num_batches=50, num_action_samples=16,
                             min_replay_size=500, actor_lr=3e-4, critic_lr=1e-3), **kw})
    learner = MPOLearner(env.observation_space, env.action_space, cfg, seed=seed)
    start = greedy_return(learner, env_id)
    obs, _ = env.reset(seed=seed)
    for t in range(1, steps + 1):
        action, logp = learner.act(obs)
        nxt, r, term, trunc, _ = env.step(action)
        learner.observe(obs, action, r, nxt, term, trunc, logp)
        obs = nxt if not (term or trunc) else env.reset()[0]
        if t % every == 0:
            diag = learner.update()
            assert diag.get("skipped_steps", 0.0) == 0.0
    return start, greedy_return(learner, env_id)


@pytest.mark.timeout(120)
def test_pendulum_continuous_improves():
    start, end = train("Pendulum-v1", steps=5000, every=100)
    assert start < -1000  # the untrained policy really is bad
    assert end > -800 and end - start > 400, (start, end)


@pytest.mark.timeout(120)
def test_cartpole_discrete_improves():
    start, end = train("CartPole-v1", steps=3000, every=100, num_batches=40)
    assert start < 40
    assert end > 75 and end > 3 * start, (start, end)

