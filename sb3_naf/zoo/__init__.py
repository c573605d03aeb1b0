"""
NAF in the rl-zoo3 workflow (``python -m sb3_naf.train``, ``sb3_naf.enjoy``, ``sb3_naf.record_video``).

:class:`NAFExperimentManager`, a subclass of rl-zoo3's ``ExperimentManager`` (``pip install sb3_naf[zoo]``), knows
the algorithm ``naf`` and the hyperparameter keys of sb3_naf from tables of its own (:data:`ALGORITHMS`,
:data:`SAMPLERS`, :data:`CONVERTERS`); ``python -m sb3_naf.train`` runs rl-zoo3's own ``train()`` with it
(:func:`rl_zoo3_function`), so every rl-zoo3 flag works unchanged. Importing this module or calling
:func:`build_experiment` changes nothing in rl-zoo3: its ``ExperimentManager``, ``ALGOS``, ``HYPERPARAMS_SAMPLER``
and ``HYPERPARAMS_CONVERTER`` stay as they are for every other algorithm and user (tested with rl-zoo3 2.9.2,
:data:`TESTED_RL_ZOO3`; the rl-zoo3 names beyond its public methods that this module relies on are listed in
:class:`NAFExperimentManager`, :func:`rl_zoo3_function` and :func:`rl_zoo3_algorithms_added`).

YAML keys that sb3_naf adds to rl-zoo3's (``zoo_configs/naf.yml`` is the packaged file, :func:`default_config_path`):

- ``noise_type: precision-ou``: NAF-P exploration, ``PrecisionOUNoise(n_actions, sigma=noise_std, ...)``, with the
  optional keys ``noise_theta`` (OU mean reversion, default 0.15), ``noise_dt`` (OU time step, default 0.01) and
  ``noise_precision_start`` (env steps of plain OU noise before NAF's precision is used, default 0). The other
  noise types (``normal``, ``ornstein-uhlenbeck``) are rl-zoo3's own.
- ``imagination_schedule: [I, l]`` (or ``{updates_per_step: I, rollout_length: l}``, optionally with
  ``imagined_buffer_size`` and ``tau``): Algorithm 2's update schedule, the arguments of
  :func:`sb3_naf.common.buffers.paper_schedule`: ``gradient_steps`` (= I, the real minibatches of each ``train()``
  call), ``replay_buffer_class`` and ``replay_buffer_kwargs`` (with the ``ImaginationSchedule`` of l imagined
  minibatches per real one, which adds the I * l imagined updates while an imagination callback runs), and ``tau``
  when given; for use with ``callback: - sb3_naf.callbacks.ImaginationRolloutCallback: {...}``.
  Setting any of those arguments beside it is an error, except that a schedule given with ``-params`` replaces the
  file's values (``-params "imagination_schedule:[1, 10]"`` on the packaged file); ``null`` means no schedule.
- ``replay_buffer_class`` may be a dotted class path (``sb3_naf.common.buffers.ImaginationReplayBuffer``).

The model-based callbacks need nothing new: rl-zoo3's ``callback:`` key takes them with their arguments, e.g.
``- sb3_naf.callbacks.MPCEpisodeCallback: {mpc_fraction: 0.5}``.

Before anything is built, the hyperparameters of every algorithm are checked (:func:`check_hyperparameters`): an env
missing from the file, a key that is neither rl-zoo3's, sb3_naf's nor a constructor argument of the algorithm, and a
callback, wrapper, policy or buffer class that cannot be imported are errors naming the key and the file.

The package, one job a module:

- :mod:`sb3_naf.zoo.registry`: what ``--algo``, ``--env``, ``-conf`` and dotted paths resolve to
  (:data:`ALGORITHMS`, :func:`algorithms`, :func:`default_config_path`, :func:`import_path`);
- :mod:`sb3_naf.zoo.hyperparams`: the hyperparameter checks and the processing of sb3_naf's keys
  (:func:`check_hyperparameters`, :func:`expand_hyperparameters`, :func:`make_precision_noise`);
- :mod:`sb3_naf.zoo.sampler`: the Optuna sampler and converter of NAF and the callbacks' model-based knobs
  (:data:`SAMPLERS`, :data:`CONVERTERS`, :data:`CALLBACK_KNOBS`);
- :mod:`sb3_naf.zoo.experiment`: the experiment manager (:class:`NAFExperimentManager`);
- :mod:`sb3_naf.zoo.build`: models from a hyperparameter file for scripts (:func:`build_experiment`);
- :mod:`sb3_naf.zoo.scripts`: rl-zoo3's scripts run with the manager, and their command lines
  (:func:`rl_zoo3_function`, :func:`rl_zoo3_algorithms_added`, :func:`command_line`).

Every name is importable from ``sb3_naf.zoo`` itself.
"""

from sb3_naf.zoo.build import ZooExperiment, build_experiment
from sb3_naf.zoo.experiment import NAFExperimentManager
from sb3_naf.zoo.hyperparams import (
    IMAGINATION_KEY,
    PRECISION_NOISE_KEYS,
    PRECISION_OU,
    RESERVED_KEYS,
    RL_ZOO_KEYS,
    SB3_NAF_KEYS,
    check_env_entry,
    check_hyperparameters,
    constructor_keys,
    expand_hyperparameters,
    imagination_arguments,
    make_precision_noise,
)
from sb3_naf.zoo.registry import (
    ALGO_NAME,
    ALGORITHMS,
    TESTED_RL_ZOO3,
    algorithm_class,
    algorithms,
    default_config_path,
    import_env_packages,
    import_path,
)
from sb3_naf.zoo.sampler import (
    CALLBACK_KNOBS,
    CONVERTERS,
    NAF_NET_ARCHS,
    ROLLOUT_LENGTH_KNOB,
    SAMPLERS,
    Converter,
    Sampler,
    apply_trial_knobs,
    convert_naf_params,
    sample_callback_knobs,
    sample_naf_params,
    trial_replay_buffer_kwargs,
    with_callback_knobs,
)
from sb3_naf.zoo.scripts import command_line, program_name, rl_zoo3_algorithms_added, rl_zoo3_function, with_default_config

__all__ = [
    "ALGORITHMS",
    "ALGO_NAME",
    "CALLBACK_KNOBS",
    "CONVERTERS",
    "IMAGINATION_KEY",
    "NAF_NET_ARCHS",
    "PRECISION_NOISE_KEYS",
    "PRECISION_OU",
    "RESERVED_KEYS",
    "RL_ZOO_KEYS",
    "ROLLOUT_LENGTH_KNOB",
    "SAMPLERS",
    "SB3_NAF_KEYS",
    "TESTED_RL_ZOO3",
    "Converter",
    "NAFExperimentManager",
    "Sampler",
    "ZooExperiment",
    "algorithm_class",
    "algorithms",
    "apply_trial_knobs",
    "build_experiment",
    "check_env_entry",
    "check_hyperparameters",
    "command_line",
    "constructor_keys",
    "convert_naf_params",
    "default_config_path",
    "expand_hyperparameters",
    "imagination_arguments",
    "import_env_packages",
    "import_path",
    "make_precision_noise",
    "program_name",
    "rl_zoo3_algorithms_added",
    "rl_zoo3_function",
    "sample_callback_knobs",
    "sample_naf_params",
    "trial_replay_buffer_kwargs",
    "with_callback_knobs",
    "with_default_config",
]
