# Benchmark-only variant for benchmarks/exploration.py: zoo_configs/naf.yml with noise_type normal, sigma 0.3
# (the paper's exploration size in its true-model runs).
Reacher-v5:
  n_timesteps: 30000
  policy: 'MlpPolicy'
  gradient_steps: 1
  noise_type: 'normal'
  noise_std: 0.3
  policy_kwargs: "dict(net_arch=dict(v=[200, 200], mu=[200, 200], l=[200, 200]))"

Swimmer-v5:
  n_timesteps: 30000
  policy: 'MlpPolicy'
  gradient_steps: 1
  noise_type: 'normal'
  noise_std: 0.3
  policy_kwargs: "dict(net_arch=dict(v=[200, 200], mu=[200, 200], l=[200, 200]))"


sb3_naf/Canada2d-v0:
  n_timesteps: 30000
  policy: 'MlpPolicy'
  gradient_steps: 1
  noise_type: 'normal'
  noise_std: 0.3
  policy_kwargs: "dict(net_arch=dict(v=[200, 200], mu=[200, 200], l=[200, 200]))"

sb3_naf/Swimmer6-v0:
  n_timesteps: 30000
  policy: 'MlpPolicy'
  gradient_steps: 1
  noise_type: 'normal'
  noise_std: 0.3
  policy_kwargs: "dict(net_arch=dict(v=[200, 200], mu=[200, 200], l=[200, 200]))"
