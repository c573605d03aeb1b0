# Benchmark-only variant (benchmarks/learning.py --algos naf_shared): NAF as in zoo_configs/naf.yml but with the
# paper's literal architecture, one 2 x 200 ReLU trunk shared by V, mu and L (NAF's default `net_arch`).
Pendulum-v1:
  n_timesteps: 10000
  policy: 'MlpPolicy'
  gradient_steps: 1
  noise_type: 'normal'
  noise_std: 0.1
  policy_kwargs: "dict(net_arch=[200, 200])"

Reacher-v5:
  n_timesteps: 30000
  policy: 'MlpPolicy'
  gradient_steps: 1
  noise_type: 'normal'
  noise_std: 0.1
  policy_kwargs: "dict(net_arch=[200, 200])"
