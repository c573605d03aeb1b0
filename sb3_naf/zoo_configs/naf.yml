# NAF hyperparameters (rl-zoo format): `python -m sb3_naf.train --algo naf --env <id>` reads this file by default;
# benchmarks/learning.py and benchmarks/acceleration.py read it directly.
# One gradient step per env step, the same work per step as SB3's DDPG/TD3/SAC defaults in the benchmarks
# (the paper used I = 5 for NAF and DDPG alike; NAF's own default is 5).
# Separate V / mu / L towers of 2 x 200 ReLU (NAF's default net_arch): on Reacher-v5 the shared 2 x 200 trunk
# collapsed in 1 of 3 seeds of benchmarks/learning.py (seed 0: -5.8 at 28k steps, -53.6 at 30k, after the loss
# jumped and log det P fell), the towers in none (benchmarks/results/learning.md).
Pendulum-v1:
  n_timesteps: 10000
  policy: 'MlpPolicy'
  gradient_steps: 1
  noise_type: 'normal'
  noise_std: 0.1
  policy_kwargs: "dict(net_arch=dict(v=[200, 200], mu=[200, 200], l=[200, 200]))"

Reacher-v5:
  n_timesteps: 30000
  policy: 'MlpPolicy'
  gradient_steps: 1
  noise_type: 'normal'
  noise_std: 0.1
  policy_kwargs: "dict(net_arch=dict(v=[200, 200], mu=[200, 200], l=[200, 200]))"

# The paper's canada2d (sb3_naf/Canada2d-v0, 100 steps per episode). Gaussian noise 0.3: benchmarks/exploration.py's
# best-evaluation returns at 20k steps were the same for Gaussian 0.3, OU and NAF-P (-22.8, -22.5, -22.7; 0.1 untried).
# plain NAF had not learned the task at 20k steps (scripted controller: -12.8): the budget is the paper-scale 100k.
sb3_naf/Canada2d-v0:
  n_timesteps: 100000
  policy: 'MlpPolicy'
  gradient_steps: 1
  noise_type: 'normal'
  noise_std: 0.3
  policy_kwargs: "dict(net_arch=dict(v=[200, 200], mu=[200, 200], l=[200, 200]))"

# The paper's local-linear-model tasks (Sec. 5.3; benchmarks/learned_models.py): fixed or low-variance initial states.
# Gaussian noise 0.3, the paper's exploration size in its model-based runs; untuned on these tasks.
sb3_naf/Peg-v0:
  n_timesteps: 20000
  policy: 'MlpPolicy'
  gradient_steps: 1
  noise_type: 'normal'
  noise_std: 0.3
  policy_kwargs: "dict(net_arch=dict(v=[200, 200], mu=[200, 200], l=[200, 200]))"

sb3_naf/CartpoleSwingup-v0:
  n_timesteps: 20000
  policy: 'MlpPolicy'
  gradient_steps: 1
  noise_type: 'normal'
  noise_std: 0.3
  policy_kwargs: "dict(net_arch=dict(v=[200, 200], mu=[200, 200], l=[200, 200]))"

sb3_naf/Reacher3FixedTarget-v0:
  n_timesteps: 20000
  policy: 'MlpPolicy'
  gradient_steps: 1
  noise_type: 'normal'
  noise_std: 0.3
  policy_kwargs: "dict(net_arch=dict(v=[200, 200], mu=[200, 200], l=[200, 200]))"

# Untuned entries (the Reacher-v5 settings above; budgets: rl-zoo's 1M for the locomotion tasks, the paper-scale
# horizon x a few thousand episodes for the sb3_naf/ domains): every env the benchmarks name has a file entry, so a
# run is reproducible from the repo. Tune before quoting numbers from them.

InvertedPendulum-v5:
  n_timesteps: 100000
  policy: 'MlpPolicy'
  gradient_steps: 1
  noise_type: 'normal'
  noise_std: 0.1
  policy_kwargs: "dict(net_arch=dict(v=[200, 200], mu=[200, 200], l=[200, 200]))"

HalfCheetah-v5:
  n_timesteps: 1000000
  policy: 'MlpPolicy'
  gradient_steps: 1
  noise_type: 'normal'
  noise_std: 0.1
  policy_kwargs: "dict(net_arch=dict(v=[200, 200], mu=[200, 200], l=[200, 200]))"

Swimmer-v5:
  n_timesteps: 1000000
  policy: 'MlpPolicy'
  gradient_steps: 1
  noise_type: 'normal'
  noise_std: 0.1
  policy_kwargs: "dict(net_arch=dict(v=[200, 200], mu=[200, 200], l=[200, 200]))"

Walker2d-v5:
  n_timesteps: 1000000
  policy: 'MlpPolicy'
  gradient_steps: 1
  noise_type: 'normal'
  noise_std: 0.1
  policy_kwargs: "dict(net_arch=dict(v=[200, 200], mu=[200, 200], l=[200, 200]))"

Ant-v5:
  n_timesteps: 1000000
  policy: 'MlpPolicy'
  gradient_steps: 1
  noise_type: 'normal'
  noise_std: 0.1
  policy_kwargs: "dict(net_arch=dict(v=[200, 200], mu=[200, 200], l=[200, 200]))"

sb3_naf/Reacher3-v0:
  n_timesteps: 200000
  policy: 'MlpPolicy'
  gradient_steps: 1
  noise_type: 'normal'
  noise_std: 0.1
  policy_kwargs: "dict(net_arch=dict(v=[200, 200], mu=[200, 200], l=[200, 200]))"

sb3_naf/Gripper-v0:
  n_timesteps: 200000
  policy: 'MlpPolicy'
  gradient_steps: 1
  noise_type: 'normal'
  noise_std: 0.1
  policy_kwargs: "dict(net_arch=dict(v=[200, 200], mu=[200, 200], l=[200, 200]))"

sb3_naf/GripperM-v0:
  n_timesteps: 200000
  policy: 'MlpPolicy'
  gradient_steps: 1
  noise_type: 'normal'
  noise_std: 0.1
  policy_kwargs: "dict(net_arch=dict(v=[200, 200], mu=[200, 200], l=[200, 200]))"

sb3_naf/Swimmer6-v0:
  n_timesteps: 300000
  policy: 'MlpPolicy'
  gradient_steps: 1
  noise_type: 'normal'
  noise_std: 0.1
  policy_kwargs: "dict(net_arch=dict(v=[200, 200], mu=[200, 200], l=[200, 200]))"

sb3_naf/AntTarget-v0:
  n_timesteps: 1000000
  policy: 'MlpPolicy'
  gradient_steps: 1
  noise_type: 'normal'
  noise_std: 0.1
  policy_kwargs: "dict(net_arch=dict(v=[200, 200], mu=[200, 200], l=[200, 200]))"

FetchReach-v4:
  n_timesteps: 20000
  policy: 'MultiInputPolicy'
  gradient_steps: 1
  noise_type: 'normal'
  noise_std: 0.1
  policy_kwargs: "dict(net_arch=dict(v=[200, 200], mu=[200, 200], l=[200, 200]))"
  replay_buffer_class: HerReplayBuffer
  replay_buffer_kwargs: "dict(goal_selection_strategy='future', n_sampled_goal=4)"
