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

# The paper's Table 1 domains (benchmarks, NAF vs DDPG / TD3 / SAC): the same SB3 defaults, NAF's budgets.
sb3_naf/CartpoleSwingup-v0:
  n_timesteps: 20000
  policy: 'MlpPolicy'
  noise_type: 'normal'
  noise_std: 0.1

sb3_naf/Reacher3-v0:
  n_timesteps: 200000
  policy: 'MlpPolicy'
  noise_type: 'normal'
  noise_std: 0.1

sb3_naf/Peg-v0:
  n_timesteps: 20000
  policy: 'MlpPolicy'
  noise_type: 'normal'
  noise_std: 0.1

sb3_naf/Canada2d-v0:
  n_timesteps: 100000
  policy: 'MlpPolicy'
  noise_type: 'normal'
  noise_std: 0.1
