# NAF hyperparameters (rl-zoo format, `python -m rl_zoo3.train --algo naf -conf zoo_configs/naf.yml` once the zoo
# entry point exists; benchmarks/learning.py reads this file directly).
# One gradient step per env step, the same work per step as SB3's DDPG/TD3/SAC defaults in the benchmarks
# (the paper used I = 5 for NAF and DDPG alike; NAF's own default is 5).
# Separate V / mu / L towers of 2 x 200 ReLU (NAF's default net_arch): on Reacher-v5 the shared 2 x 200 trunk
# collapsed in 1 of 3 seeds of benchmarks/learning.py (seed 0: -5.8 at 28k steps, -53.6 at 30k, after the loss
# jumped and log det P fell), the towers in none (benchmarks/results/learning.md).
Pendulum-v1:
  n_timesteps: 10000
  policy: 'MlpPolicy'
  gradient_steps: 1
  noise_type: 'normal'
  noise_std: 0.1
  policy_kwargs: "dict(net_arch=dict(v=[200, 200], mu=[200, 200], l=[200, 200]))"

Reacher-v5:
  n_timesteps: 30000
  policy: 'MlpPolicy'
  gradient_steps: 1
  noise_type: 'normal'
  noise_std: 0.1
  policy_kwargs: "dict(net_arch=dict(v=[200, 200], mu=[200, 200], l=[200, 200]))"
