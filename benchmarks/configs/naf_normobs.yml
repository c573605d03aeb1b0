# Benchmark-only variant for benchmarks/canada2d_behaviour.py (issue 20's diagnosis): zoo_configs/naf.yml's Canada2d
# entry with the observations normalised by running statistics (rl-zoo3's VecNormalize, rewards as they are).
# Canada2d's observation scales differ by 100x (joint velocities: std 2-3; puck and target coordinates: 0.13-0.18; puck
# velocity: 0.03, under N(0, 0.3) noise), so a moving puck barely shows in the raw inputs. Batch normalisation, the
# paper's setting (configs/naf_bn.yml), made the evaluations worse (benchmarks/results/canada2d_bn.md).
sb3_naf/Canada2d-v0:
  n_timesteps: 200000
  policy: 'MlpPolicy'
  gradient_steps: 1
  noise_type: 'normal'
  noise_std: 0.3
  normalize: "{'norm_obs': True, 'norm_reward': False}"
  policy_kwargs: "dict(net_arch=dict(v=[200, 200], mu=[200, 200], l=[200, 200]))"
