# Baseline used by benchmarks/learning.py: SB3's td3 defaults, plus Gaussian exploration noise 0.1
# (the setting whose Reacher-v5 reference numbers are quoted in the issues).
Pendulum-v1:
  n_timesteps: 10000
  policy: 'MlpPolicy'
  noise_type: 'normal'
  noise_std: 0.1

Reacher-v5:
  n_timesteps: 30000
  policy: 'MlpPolicy'
  noise_type: 'normal'
  noise_std: 0.1
