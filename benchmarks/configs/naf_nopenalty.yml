# Benchmark-only variant (benchmarks/learning.py --algos naf naf_nopenalty --tag mu_penalty): NAF as in
# zoo_configs/naf.yml without the mu saturation penalty (mu_penalty_coef=0, Algorithm 1's plain loss), for the
# ablation of NAF's default-on penalty (mu_penalty_coef=0.1).
Pendulum-v1:
  n_timesteps: 10000
  policy: 'MlpPolicy'
  gradient_steps: 1
  noise_type: 'normal'
  noise_std: 0.1
  mu_penalty_coef: 0.0
  policy_kwargs: "dict(net_arch=dict(v=[200, 200], mu=[200, 200], l=[200, 200]))"

Reacher-v5:
  n_timesteps: 30000
  policy: 'MlpPolicy'
  gradient_steps: 1
  noise_type: 'normal'
  noise_std: 0.1
  mu_penalty_coef: 0.0
  policy_kwargs: "dict(net_arch=dict(v=[200, 200], mu=[200, 200], l=[200, 200]))"
