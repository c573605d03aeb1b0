# Benchmark-only variant for benchmarks/learning.py on sb3_naf/Canada2d-v0: zoo_configs/naf.yml's entry with Gaussian
# noise 0.1 instead of 0.3 (issue 20's diagnosis: 0.3 was never compared with a smaller noise on this task), at the
# paper's budget (NAF learned canada2d in 1970 episodes, about 200k steps).
sb3_naf/Canada2d-v0:
  n_timesteps: 200000
  policy: 'MlpPolicy'
  gradient_steps: 1
  noise_type: 'normal'
  noise_std: 0.1
  policy_kwargs: "dict(net_arch=dict(v=[200, 200], mu=[200, 200], l=[200, 200]))"
