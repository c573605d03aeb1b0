# Baseline used by benchmarks/learning.py: SB3's SAC defaults (its own entropy-driven exploration, no added noise).
Pendulum-v1:
  n_timesteps: 10000
  policy: 'MlpPolicy'

Reacher-v5:
  n_timesteps: 30000
  policy: 'MlpPolicy'
