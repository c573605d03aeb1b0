# NAF hyperparameters (rl-zoo format, `python -m rl_zoo3.train --algo naf -conf zoo_configs/naf.yml` once the zoo
# entry point exists; benchmarks/learning.py reads this file directly).
# One gradient step per env step, the same work per step as SB3's DDPG/TD3/SAC defaults in the benchmarks
# (the paper used I = 5 for NAF and DDPG alike; NAF's own default is 5).
# Separate V / mu / L towers of 2 x 200 ReLU: on Reacher-v5 (seed 0, 30k steps) the shared 2 x 200 trunk
# collapsed once P's log-determinant dropped (-5.6 -> -59.8 evaluation return between 25k and 30k steps),
# the towers did not (-4.7, -3.7, -4.7 at 20k / 25k / 30k).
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
