# Benchmark-only variant (benchmarks/learning.py --algos naf naf_nopenalty naf_lr1e2 naf_lr1e2_nopenalty --tag mu_penalty):
# NAF as in zoo_configs/naf.yml with the paper's largest learning rate (1e-2, from its grid {1e-4, 1e-3, 1e-2}), 
# where mu's pre-tanh activation leaves tanh's useful range (the default penalty on).
Pendulum-v1:
  n_timesteps: 10000
  policy: 'MlpPolicy'
  learning_rate: 0.01
  gradient_steps: 1
  noise_type: 'normal'
  noise_std: 0.1
  policy_kwargs: "dict(net_arch=dict(v=[200, 200], mu=[200, 200], l=[200, 200]))"

Reacher-v5:
  n_timesteps: 30000
  policy: 'MlpPolicy'
  learning_rate: 0.01
  gradient_steps: 1
  noise_type: 'normal'
  noise_std: 0.1
  policy_kwargs: "dict(net_arch=dict(v=[200, 200], mu=[200, 200], l=[200, 200]))"

