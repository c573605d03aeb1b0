"""
The update schedule of training with imagined data: how many real and imagined minibatches each ``train()`` call of
the algorithm takes, and the target network's rate. One object holds all of it (the configuration and the state:
switch-off, sample counters), owned by the model and saved with it.

Where it lives: in the model's ``replay_buffer_kwargs["schedule"]``. That is the one place that SB3 both saves with
the model (``model.save``; every algorithm, TD3 / SAC / DDPG included) and hands to the buffer it builds, in
``__init__`` and in ``load``; the :class:`~sb3_naf.common.buffers.ImaginationReplayBuffer` holds the same object and
asks it, at every ``sample()``, whether the minibatch is real or imagined. A model loaded without its buffer builds
a new buffer around the saved schedule, so a switch-off travels with the model; a buffer loaded with
``load_replay_buffer`` is given the model's schedule back when an imagination callback starts
(:func:`~sb3_naf.common.buffers.bind_schedule`).
"""

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any


class ImaginationSchedule:
    """
    Algorithm 2's or MBPO's update schedule.

    Units: SB3 counts ``gradient_steps`` per ``train()`` call, one call per ``train_freq`` vectorised steps (with
    ``n_envs`` envs one vectorised step collects ``n_envs`` real transitions). The schedule keeps that unit: the
    algorithm's own ``gradient_steps`` is I, the real minibatches of each call, with or without imagination.

    - **paper** (``real_ratio=None``, ``imagined_per_real=l``): while imagination is on (an imagination callback is
      attached, the schedule is not switched off) and imagined rows exist, each ``train()`` call takes I real and
      I * l imagined minibatches, one real then ``l`` imagined in turn; otherwise I real ones, as plain NAF. With
      ``spread_tau`` the target network moves per call as far as without imagination: its rate is the algorithm's
      ``tau / (1 + l)`` during the call [sb3_naf]; without it, ``tau`` after every update [paper, Algorithm 2].
    - **MBPO** (``real_ratio=r``): each of the algorithm's ``gradient_steps`` minibatches holds ``round(r * B)`` real
      rows and the rest imagined [MBPO: r = 0.05]; all real while imagination is off or no imagined row exists.

    The I * l imagined updates exist only for the length of a ``train()`` call: :meth:`lend` raises the algorithm's
    ``gradient_steps`` (and ``tau``) just before it and :meth:`restore` puts the algorithm's own values back right
    after, so that ``model.gradient_steps`` / ``model.tau`` read (and save) the user's values at every other moment.

    :param imagined_per_real: l, imagined minibatches per real one (paper schedule); 0 with ``real_ratio``
    :param real_ratio: fraction of real rows in each minibatch (MBPO schedule), or None for the paper schedule
    :param spread_tau: paper schedule: the algorithm's ``tau`` is a rate per real minibatch, spread over each call's
        1 + l updates
    """

    def __init__(self, imagined_per_real: int = 0, real_ratio: float | None = None, spread_tau: bool = False) -> None:
        if imagined_per_real < 0:
            raise ValueError(f"imagined_per_real must be >= 0, got {imagined_per_real}")
        if real_ratio is not None and not 0.0 <= real_ratio <= 1.0:
            raise ValueError(f"real_ratio must be in [0, 1] or None, got {real_ratio}")
        if (real_ratio is None) == (imagined_per_real == 0):
            raise ValueError(
                "choose one sampling schedule: imagined_per_real=l > 0 with real_ratio=None (the paper's: l imagined "
                "minibatches per real one), or real_ratio=r with imagined_per_real=0 (MBPO's mixed minibatches)"
            )
        if spread_tau and real_ratio is not None:
            raise ValueError("spread_tau belongs to the paper schedule (imagined_per_real=l), not to real_ratio")
        self.imagined_per_real = int(imagined_per_real)
        self.real_ratio = None if real_ratio is None else float(real_ratio)
        self.spread_tau = bool(spread_tau)
        #: True once imagination was switched off (``ImaginationRolloutCallback(stop_after_episodes=...)``): every
        #: minibatch is real from then on, and no new imagination callback may start (:meth:`switch_on` allows it)
        self.switched_off = False
        #: rows sampled from each part (what ``imagination/real_sampled`` / ``imagined_sampled`` report)
        self.n_real_sampled = 0
        self.n_imagined_sampled = 0
        #: minibatches that were all real / all imagined (paper schedule) or mixed (MBPO)
        self.n_real_minibatches = 0
        self.n_imagined_minibatches = 0
        self._reset_runtime()

    def _reset_runtime(self) -> None:
        # Not saved: whether an imagination callback runs now, and what lend() changed on the algorithm.
        self._attached = False
        self._lent: tuple[Any, int, float | None] | None = None
        self._phase = 0

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        for key in ("_attached", "_lent", "_phase"):
            state.pop(key, None)
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._reset_runtime()  # a loaded schedule is detached until an imagination callback attaches it

    def __repr__(self) -> str:
        form = (
            f"real_ratio={self.real_ratio}" if self.real_ratio is not None else f"imagined_per_real={self.imagined_per_real}"
        )
        return (
            f"ImaginationSchedule({form}, spread_tau={self.spread_tau}, switched_off={self.switched_off}, "
            f"real_sampled={self.n_real_sampled}, imagined_sampled={self.n_imagined_sampled})"
        )

    def state_equal(self, other: "ImaginationSchedule") -> bool:
        """Whether two schedules have the same configuration and state (counters included)."""
        return self.__getstate__() == other.__getstate__()

    # ----------------------------------------------------------------------------------------------------------------
    # on / off
    @property
    def attached(self) -> bool:
        """Whether an imagination callback is running on this schedule's model (imagined rows are sampled only then)."""
        return self._attached

    def attach(self) -> None:
        """Imagined rows may be sampled (an imagination callback starts); refused after a switch-off."""
        if self.switched_off:
            raise ValueError(
                "Imagination was switched off on this model (an ImaginationRolloutCallback's stop_after_episodes), so "
                "a new imagination callback's rows would never be trained on. Go on with the same callback (or the "
                "one restored with ImaginationRolloutCallback.load), or switch it on again to imagine anew "
                "(model.replay_buffer.schedule.switch_on())"
            )
        self._attached = True

    def detach(self) -> None:
        """No imagined row is sampled until :meth:`attach` (an imagination callback ended)."""
        self._attached = False

    def switch_off(self) -> None:
        """Imagination off for good: every minibatch real, I updates per ``train()`` call (saved with the model)."""
        self.switched_off = True

    def switch_on(self) -> None:
        """Undo :meth:`switch_off` (a new imagination callback may then start)."""
        self.switched_off = False

    def imagining(self, has_imagined: bool) -> bool:
        """
        :param has_imagined: whether the buffer stores imagined rows
        :return: whether minibatches take imagined rows now
        """
        return self._attached and not self.switched_off and has_imagined

    # ----------------------------------------------------------------------------------------------------------------
    # the updates of one train() call
    def updates(self, real_updates: int, has_imagined: bool) -> int:
        """
        :param real_updates: I, the real minibatches of a ``train()`` call (the algorithm's ``gradient_steps``)
        :param has_imagined: whether the buffer stores imagined rows
        :return: the minibatches of the call: I * (1 + l) while the paper schedule imagines, else I
        """
        if self.real_ratio is None and self.imagining(has_imagined):
            return real_updates * (1 + self.imagined_per_real)
        return real_updates

    def target_rate(self, tau: float, has_imagined: bool) -> float:
        """
        :param tau: the algorithm's Polyak rate
        :param has_imagined: whether the buffer stores imagined rows
        :return: the rate per update during a ``train()`` call
        """
        if self.spread_tau and self.imagining(has_imagined):
            return tau / (1 + self.imagined_per_real)
        return tau

    def lend(self, algorithm: Any, has_imagined: bool) -> None:
        """
        Just before a ``train()`` call: the algorithm's ``gradient_steps`` and ``tau`` become this call's
        (:meth:`updates`, :meth:`target_rate`); :meth:`restore` puts its own values back. Idempotent until then.

        :param algorithm: the SB3 off-policy algorithm
        :param has_imagined: whether the buffer stores imagined rows
        """
        if self._lent is not None:
            return
        if self.real_ratio is None and algorithm.gradient_steps < 0 and self.imagining(has_imagined):
            raise ValueError(
                "The paper schedule counts I real updates per train() call: gradient_steps=-1 (one per env step "
                "collected) has no fixed I. Pass gradient_steps=I >= 1 (paper_schedule(I, l) does)"
            )
        tau = getattr(algorithm, "tau", None)
        self._lent = (algorithm, int(algorithm.gradient_steps), tau)
        self._phase = 0
        if algorithm.gradient_steps > 0:
            algorithm.gradient_steps = self.updates(int(algorithm.gradient_steps), has_imagined)
        if tau is not None:
            algorithm.tau = self.target_rate(tau, has_imagined)

    def restore(self) -> None:
        """Right after a ``train()`` call: the algorithm's own ``gradient_steps`` and ``tau`` back."""
        if self._lent is None:
            return
        algorithm, gradient_steps, tau = self._lent
        algorithm.gradient_steps = gradient_steps
        if tau is not None:
            algorithm.tau = tau
        self._lent = None

    @contextmanager
    def lent(self, algorithm: Any, has_imagined: bool) -> Iterator[None]:
        """:meth:`lend` for the ``with`` block (a ``train()`` call made outside SB3's loop), then :meth:`restore`."""
        already = self._lent is not None
        self.lend(algorithm, has_imagined)
        try:
            yield
        finally:
            if not already:
                self.restore()

    # ----------------------------------------------------------------------------------------------------------------
    # one minibatch
    def split(self, batch_size: int, has_imagined: bool) -> tuple[int, int]:
        """
        The rows of the next minibatch, counted.

        :param batch_size: B
        :param has_imagined: whether the buffer stores imagined rows
        :return: (real rows, imagined rows)
        """
        if not self.imagining(has_imagined):
            n_real = batch_size
        elif self.real_ratio is None:  # one real minibatch, then imagined_per_real imagined ones
            n_real = batch_size if self._phase == 0 else 0
            self._phase = (self._phase + 1) % (1 + self.imagined_per_real)
        else:
            n_real = round(self.real_ratio * batch_size)
        n_imagined = batch_size - n_real
        self.n_real_sampled += n_real
        self.n_imagined_sampled += n_imagined
        if n_imagined == 0:
            self.n_real_minibatches += 1
        elif n_real == 0:
            self.n_imagined_minibatches += 1
        return n_real, n_imagined
