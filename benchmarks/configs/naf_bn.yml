# Benchmark-only variant for benchmarks/learning.py on sb3_naf/Canada2d-v0 (issue 20's diagnosis): zoo_configs/naf.yml's
# entry with batch normalisation of the inputs and hidden layers, the paper's setting in its Table 2 runs (appendix 1.5:
# "batch normalization is on, learning rate is 1e-3, and exploration size is 0.3"). Canada2d's observation scales differ
# by 100x (joint velocities: std 2-3; puck and target coordinates: 0.13-0.18; puck velocity: 0.03, under N(0, 0.3) noise).
sb3_naf/Canada2d-v0:
  n_timesteps: 200000
  policy: 'MlpPolicy'
  gradient_steps: 1
  noise_type: 'normal'
  noise_std: 0.3
  policy_kwargs: "dict(net_arch=dict(v=[200, 200], mu=[200, 200], l=[200, 200]), batch_norm=True)"
