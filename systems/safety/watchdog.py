r"""Command watchdog (stop when the command stream stops) and the stamping block that
feeds it (and injects the "stream stops" fault).

* :class:`CommandWatchdog` — passes a fresh ``command`` through; when no fresh sample has
  arrived within ``timeout`` [s] it brakes (a ramp of each axis to zero, or an immediate
  zero) and reports STALE; it recovers when fresh commands return.
* :class:`CommandStamp` — samples a ``command`` every period and outputs it with the
  ``stamp`` (time of the last sample); it stops sampling between ``stop_time`` and
  ``resume_time``: the stream "stops" (held command, frozen stamp).

Course notes (L21, §04 Sécurité, "Surveillance"): chien de garde de commande — arrêt si pas
de /cmd_vel depuis 200 ms.
"""

from __future__ import annotations

import enum
import math
import numbers

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from modelfirst.systems.validation import check_positive, check_vector


class WatchdogStatus(enum.IntEnum):
    """Value of :class:`CommandWatchdog`'s ``status`` port (the last update)."""

    OK = 0  # fresh command passed through
    STALE = 1  # no fresh sample within the timeout (or recovering): braking
    NEVER_RECEIVED = 2  # no fresh sample yet since the start: zero command
    INVALID_INPUT = 3  # a fresh but non-finite command: braking


def _size(value) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
        raise ValueError(f"size must be a positive integer; found {value!r}")
    return int(value)


def brake(command, decel, period: float) -> np.ndarray:
    r"""One braking step: each axis moves towards zero by ``decel_i · period`` and stops
    there, :math:`u_i \leftarrow \mathrm{sign}(u_i)\max(|u_i| - d_i T, 0)`; ``decel``
    ``None`` gives zero at once (NaN stays NaN). Computed on floats: a step costs a few
    microseconds, not the tens of a numpy call chain on a 2-vector."""
    command = np.asarray(command, float).ravel().tolist()
    if decel is None:
        return np.zeros(len(command))
    steps = (np.broadcast_to(np.asarray(decel, float), (len(command),)) * period).tolist()
    out = []
    for u, step in zip(command, steps, strict=True):
        sign = 1.0 if u > 0.0 else (-1.0 if u < 0.0 else (0.0 if u == 0.0 else math.nan))
        magnitude = abs(u) - step
        out.append(sign * (magnitude if magnitude > 0.0 else 0.0))
    return np.array(out)


class CommandWatchdog(LeafSystem):
    r"""Brake when the command stream stops: the command watchdog (the course's "chien de
    garde de commande").

    .. pydrake_system::

        name: CommandWatchdog
        input_ports:
        - command
        - stamp
        output_ports:
        - command
        - status

    Ports
    -----
    command : (size,)
        The command to guard (``(v [m/s], ω [rad/s])`` by default).
    stamp : (1,)
        Time [s] of the command's last fresh sample (a :class:`CommandStamp`, or the
        receive time of a hardware link); NaN: never received.
    command (output) : (size,)
        The command passed through, or the braking command.
    status : (1,)
        A :class:`WatchdogStatus`.

    Parameters
    ----------
    size : int
        Number of command axes.
    timeout : float
        [s]; a sample is fresh while :math:`t - \text{stamp} \le` timeout (course: 0.2 s).
    period : float
        [s] between updates (all in simulated time).
    decel : per axis, > 0, or None
        Braking rate [unit/s] per axis (default Nav2's 2.5 m/s², 3.2 rad/s²); ``None``:
        the braking command is zero at once.
    recover_count : int
        Fresh samples (each with a newer stamp than the last seen) needed to leave STALE,
        NEVER_RECEIVED or INVALID_INPUT; until then the block keeps braking.

    At each update :math:`t_k`: a finite, fresh command with status OK is passed through
    and held. Otherwise the output brakes from the last output — the last good command —
    one step per update (:func:`brake`):

    .. math::

        u_i(t_b + jT) = \mathrm{sign}(u_{0,i})\max\big(|u_{0,i}| - d_i (j + 1) T,\ 0\big)

    where :math:`t_b` is the first update with :math:`t_b - t_s > \text{timeout}` (t_s the
    last stamp). So braking starts at most ``timeout + period`` after the last fresh
    sample (the worst-case latency), and axis i reads zero from
    :math:`t_b + (\lceil |u_{0,i}|/(d_i T)\rceil - 1) T`, at most :math:`|u_{0,i}|/d_i`
    after the stream went stale (:math:`t_s` + timeout). Before the first fresh sample
    the output is zero and the status NEVER_RECEIVED. A stamp that becomes non-finite
    after a fresh one counts as stale; a finite stamp in the future counts as fresh.

    A stamp produced by a discrete block updating at the same instants is read before it
    updates: it is one period old while the stream runs, so ``timeout`` must exceed the
    stamping period (otherwise every sample looks stale).

    References
    ----------
    Course notes L21 §04 (Surveillance: arrêt si pas de /cmd_vel depuis 200 ms); Nav2's
    velocity smoother ``velocity_timeout``; ArduPilot Rover's GUIDED command timeout.

    Example
    -------
    >>> from pydrake.systems.framework import DiagramBuilder
    >>> from pydrake.systems.primitives import ConstantVectorSource
    >>> builder = DiagramBuilder()
    >>> source = builder.AddSystem(ConstantVectorSource([0.5, 0.0]))
    >>> stamp = builder.AddSystem(CommandStamp(period=1 / 64, stop_time=1.0))
    >>> watchdog = builder.AddSystem(CommandWatchdog(timeout=0.25, decel=(1.0, 1.0)))
    >>> _ = builder.Connect(source.get_output_port(), stamp.GetInputPort("command"))
    >>> for name in ("command", "stamp"):
    ...     _ = builder.Connect(stamp.GetOutputPort(name), watchdog.GetInputPort(name))
    """

    def __init__(
        self,
        size: int = 2,
        *,
        timeout: float = 0.2,
        period: float = 1 / 64,
        decel=(2.5, 3.2),
        recover_count: int = 1,
    ):
        super().__init__()
        self.size = _size(size)
        self.timeout = check_positive("timeout", timeout)
        self.period = check_positive("period", period)
        if decel is None:
            self.decel = None
        else:
            array = np.atleast_1d(np.asarray(decel, dtype=float))
            if array.size == 1:
                array = np.full(self.size, array[0])
            self.decel = check_vector("decel", array, self.size)
            if np.any(self.decel <= 0):
                raise ValueError(f"decel must be > 0 per axis (or None); found {self.decel}")
        if (
            isinstance(recover_count, bool)
            or not isinstance(recover_count, numbers.Integral)
            or recover_count < 1
        ):
            raise ValueError(f"recover_count must be a positive integer; found {recover_count!r}")
        self.recover_count = int(recover_count)
        self._zeros = [0.0] * self.size
        self._command = self.DeclareVectorInputPort("command", self.size)
        self._stamp = self.DeclareVectorInputPort("stamp", 1)
        self._output = self.DeclareDiscreteState(self.size)
        self._status = self.DeclareDiscreteState(
            BasicVector([float(WatchdogStatus.NEVER_RECEIVED)])
        )
        # (fresh samples counted while recovering, last stamp seen; NaN: none yet)
        self._memory = self.DeclareDiscreteState(BasicVector([0.0, np.nan]))
        self.DeclarePeriodicUnrestrictedUpdateEvent(self.period, 0.0, self._update)
        self.DeclareStateOutputPort("command", self._output)
        self.DeclareStateOutputPort("status", self._status)

    def _update(self, context, state):
        now = context.get_time()
        stamp = float(self._stamp.Eval(context)[0])
        previous = WatchdogStatus(round(context.get_discrete_state(self._status).GetAtIndex(0)))
        count, last_stamp = context.get_discrete_state(self._memory).get_value().tolist()
        received = math.isfinite(last_stamp)
        fresh = math.isfinite(stamp) and now - stamp <= self.timeout
        command = None
        if not fresh:
            status = WatchdogStatus.STALE if received else WatchdogStatus.NEVER_RECEIVED
            count = 0.0
        else:
            command = self._command.Eval(context)
            newer = not received or stamp > last_stamp
            last_stamp = stamp
            if not all(map(math.isfinite, command.tolist())):
                status, count, command = WatchdogStatus.INVALID_INPUT, 0.0, None
            elif previous == WatchdogStatus.OK:
                status = WatchdogStatus.OK
            else:
                count += 1.0 if newer else 0.0
                if count >= self.recover_count:
                    status, count = WatchdogStatus.OK, 0.0
                else:
                    status, command = previous, None
        if status == WatchdogStatus.OK:
            out = command  # set_value copies it
        elif status == WatchdogStatus.NEVER_RECEIVED:
            out = self._zeros
        else:
            output = context.get_discrete_state(self._output).get_value()
            out = brake(output, self.decel, self.period)
        state.get_mutable_discrete_state(self._output).set_value(out)
        state.get_mutable_discrete_state(self._status).set_value([float(status)])
        state.get_mutable_discrete_state(self._memory).set_value([count, last_stamp])


class CommandStamp(LeafSystem):
    r"""Sample a command and stamp it: the sender side of a command stream, and the fault
    injector of the watchdog-stop scenario.

    .. pydrake_system::

        name: CommandStamp
        input_ports:
        - command
        output_ports:
        - command
        - stamp

    Every ``period`` [s], at :math:`t_k = kT`, while :math:`t_k \le` ``stop_time`` or
    :math:`t_k \ge` ``resume_time``, the ``command`` (size) is sampled: output
    ``command`` holds it and ``stamp`` (1) is :math:`t_k` [s]. Between the two times the
    stream "stops": the command is held and the stamp frozen at the last sample. Before
    the first sample the command is zero and the stamp NaN (never received). The
    command is passed as is (NaN included: the receiver judges it).

    Parameters
    ----------
    size : int
        Number of command axes.
    period : float
        [s] between samples.
    stop_time, resume_time : float
        [s]; default +inf (never stops; never resumes).

    Example
    -------
    >>> stamp = CommandStamp(period=1 / 64, stop_time=2.0, resume_time=3.0)
    """

    def __init__(self, size: int = 2, *, period: float, stop_time=np.inf, resume_time=np.inf):
        super().__init__()
        self.size = _size(size)
        self.period = check_positive("period", period)
        for name, value in (("stop_time", stop_time), ("resume_time", resume_time)):
            if isinstance(value, bool) or not isinstance(value, numbers.Real) or np.isnan(value):
                raise ValueError(f"{name} must be a real number (inf: never); found {value!r}")
        if resume_time < stop_time:
            raise ValueError(f"resume_time must be >= stop_time; found {resume_time} < {stop_time}")
        self.stop_time, self.resume_time = float(stop_time), float(resume_time)
        self._input = self.DeclareVectorInputPort("command", self.size)
        self._command = self.DeclareDiscreteState(self.size)
        self._stamp = self.DeclareDiscreteState(BasicVector([np.nan]))
        self.DeclarePeriodicUnrestrictedUpdateEvent(self.period, 0.0, self._update)
        self.DeclareStateOutputPort("command", self._command)
        self.DeclareStateOutputPort("stamp", self._stamp)

    def sampling(self, t: float) -> bool:
        """Whether an update at time ``t`` [s] samples the command."""
        return t <= self.stop_time or t >= self.resume_time

    def _update(self, context, state):
        now = context.get_time()
        if self.sampling(now):
            state.get_mutable_discrete_state(self._command).set_value(self._input.Eval(context))
            state.get_mutable_discrete_state(self._stamp).set_value([now])


__all__ = ["CommandStamp", "CommandWatchdog", "WatchdogStatus", "brake"]
