# Benchmark-only variant for benchmarks/canada2d_behaviour.py (issue 20's diagnosis): zoo_configs/naf.yml's Canada2d
# entry on the env with the blade-to-puck shaping weighted as the puck-to-target distance (blade_weight 1.0 instead of
# 0.1). Plain NAF's training episodes keep the blade about as far from the puck as a still arm does
# (benchmarks/results/canada2d_behaviour.md); this asks whether a stronger pull toward the puck changes that.
sb3_naf/Canada2d-v0:
  n_timesteps: 200000
  policy: 'MlpPolicy'
  gradient_steps: 1
  noise_type: 'normal'
  noise_std: 0.3
  env_kwargs:
    blade_weight: 1.0
  policy_kwargs: "dict(net_arch=dict(v=[200, 200], mu=[200, 200], l=[200, 200]))"
