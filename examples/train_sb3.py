"""Train a Stable-Baselines3 PPO agent through the shield on ``cavshield/Freeway-v0``, then evaluate it.

python examples/train_sb3.py --timesteps 20000 --save ppo_freeway.zip
"""

import argparse

import gymnasium as gym
from stable_baselines3 import PPO

import cavshield.env  # noqa: F401  (registers cavshield/Freeway-v0)
from cavshield.env.scenarios.freeway import FreewayConfig

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--timesteps", type=int, default=20_000, help="PPO training steps (decisions of 1 s)")
parser.add_argument("--vehicles", type=int, default=30, help="vehicles on the ring (half of them CAVs)")
parser.add_argument("--episode-steps", type=int, default=60, help="decisions per episode")
parser.add_argument("--n-steps", type=int, default=512, help="PPO rollout length")
parser.add_argument("--save", default=None, help="write the trained model here (.zip)")
args = parser.parse_args()

# One CAV learns; the other CAVs drive IDM + MOBIL; every proposal goes through the shield.
freeway = FreewayConfig(n_vehicles=args.vehicles, cav_ratio=0.5)
env = gym.make("cavshield/Freeway-v0", others="idm-mobil", freeway=freeway, episode_steps=args.episode_steps, seed=0)
model = PPO("MlpPolicy", env, n_steps=args.n_steps, batch_size=min(64, args.n_steps), seed=0, verbose=0)
model.learn(total_timesteps=args.timesteps)
obs, _ = env.reset(seed=1)
episode_return, unsafe, done = 0.0, 0, False
while not done:  # one evaluation episode; the ground-truth audit counts unsafe executed actions
    action, _ = model.predict(obs, deterministic=True)
    obs, reward, terminated, truncated, info = env.step(int(action))
    episode_return, unsafe, done = episode_return + reward, unsafe + info["unsafe"], terminated or truncated
print(f"episodic return {episode_return:.2f}, unsafe actions executed: {unsafe}")
if args.save:
    model.save(args.save)
