r"""MAVLink bridges: LeafSystems with the ports of the plant they replace.

* :class:`RoverBridge` — the ``Unicycle``'s ports: ``command`` (v [m/s], ω [rad/s])
  in, ``pose`` (x, y, θ) out; ArduPilot Rover GUIDED (:mod:`modelfirst.hw.rover`).
* :class:`CopterBridge` — the ``MulticopterVelocity``'s ports: ``command``
  (v_x, v_y, v_z [m/s] world frame, ψ̇ [rad/s]) in, or with
  ``control="attitude"`` the ``Multicopter``'s ``attitude`` (φ, θ [rad],
  ψ̇ [rad/s], thrust [N]); ``state`` (x, y, z, velocities, φ, θ, ψ) out; plus a
  ``land`` input (> 0.5: land). ArduPilot Copter GUIDED or PX4 OFFBOARD
  (:mod:`modelfirst.hw.copter`).
* :class:`MotorBridge` — the ``DcMotor``'s ports: ``control`` (voltage [V]) in,
  ``state`` (ω [rad/s]) out (:mod:`modelfirst.hw.motor`).

A bridge is a thin shell around :class:`~modelfirst.hw.machine.BridgeMachine` (the
connection state machine: phases, requests, failsafes; plain Python) and a vehicle
:class:`~modelfirst.hw.machine.Profile`. It adds the ports, keeps the machine's
:class:`~modelfirst.hw.machine.VehicleState` as abstract state, and does the I/O in
the events allowed to:

* a periodic unrestricted update every ``receive_period`` (non-blocking poll of the
  link): the machine takes what arrived, the command's health and the wall clock and
  decides the state and the COMMAND_LONGs to send, which it leaves in the state
  (``outbox``);
* publish events, which only send: the ``outbox`` on the same period (Drake's
  Simulator handles the update due at t at the start of its step from t and the
  publishes due at t + period at the end of that step, so each outbox is sent once, by
  the publish that follows its update, in the same ``AdvanceTo`` of a paced loop; a new
  Simulator's initialization publishes the outbox it finds once more), the setpoint at
  ``setpoint_rate`` and the heartbeat at 1 Hz, both only while the controller is
  healthy (:meth:`BridgeMachine.setpoint <modelfirst.hw.machine.BridgeMachine.setpoint>`,
  :meth:`~modelfirst.hw.machine.BridgeMachine.heartbeat`).

Healthy means a finite command and, when the optional input ``controller_ok`` is
connected, a value above 0.5 there: wire it to what knows that the command is fresh
and sound (an MPC's status, an estimator's consistency check, the watchdog of a
network-fed command). Otherwise the bridge brakes for
:data:`~modelfirst.hw.machine.BRAKE_TIME`, then the stream stops so the autopilot's
own timeout takes over; the reason is ``link_status``'s ``command_fault``.

Every bridge adds ``link_status`` (:data:`~modelfirst.hw.machine.LINK_STATUS_FIELDS`)
and ``telemetry`` (:data:`~modelfirst.hw.telemetry.TELEMETRY_FIELDS`). Both, like the
plant-like output, depend on the abstract state only: ``link_status`` reports the
heartbeat's age and the link's counters (rejected frames, sequence gaps) as they were
at the last update, which copies them into the state. STATUSTEXT messages are kept in
the state (the last 20, with severity) and handed to ``on_statustext``.

At the end of a session (or on an error, or Ctrl-C) send the profile's safe stop:
:func:`modelfirst.hw.session.safe_stop`.
"""

from __future__ import annotations

import time
from copy import deepcopy

from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from modelfirst.hw.copter import CopterProfile
from modelfirst.hw.link import MavlinkLink
from modelfirst.hw.machine import (
    LINK_STATUS_FIELDS,
    BridgeMachine,
    CommandFault,
    Profile,
    VehicleState,
    command_fault,
)
from modelfirst.hw.motor import MotorProfile
from modelfirst.hw.rover import RoverProfile
from modelfirst.hw.telemetry import TELEMETRY_FIELDS
from modelfirst.systems.plants import Multicopter
from modelfirst.systems.validation import check_positive


class MavlinkBridge(LeafSystem):
    """A vehicle behind a MAVLink link, with the ports of its ``profile`` (module text).

    .. pydrake_system::

        name: MavlinkBridge
        input_ports:
        - <profile.input_name> (command, attitude or control)
        - controller_ok (optional)
        - land (optional; profiles with a land input)
        output_ports:
        - <profile.output_name> (pose or state)
        - link_status
        - telemetry

    Parameters
    ----------
    link : MavlinkLink
        The link (an I/O resource, not state).
    profile : Profile
        :class:`~modelfirst.hw.rover.RoverProfile`,
        :class:`~modelfirst.hw.copter.CopterProfile`,
        :class:`~modelfirst.hw.motor.MotorProfile` or another subclass.
    setpoint_rate : float
        [Hz] of the setpoint stream.
    receive_period : float
        [s] between two receive updates (and COMMAND_LONG publishes).
    link_loss_heartbeats : int
        Missed heartbeats (1 Hz) after which the link is lost.
    target_system, target_component : int
        The autopilot's MAVLink address.
    on_statustext : callable or None
        ``(severity, text)`` for each STATUSTEXT received.
    clock : callable
        The wall clock [s] (monotonic) the machine runs on.
    step_timer : StepTimer or None
        Instrumentation: records the cost of each event call
        (:class:`~modelfirst.hw.probe.StepTimer`).
    """

    def __init__(
        self,
        link: MavlinkLink,
        profile: Profile,
        *,
        setpoint_rate: float = 20.0,
        receive_period: float = 0.01,
        link_loss_heartbeats: int = 4,
        on_link_recovery: str = "hold",
        target_system: int = 1,
        target_component: int = 1,
        on_statustext=None,
        clock=time.monotonic,
        step_timer=None,
    ):
        super().__init__()
        self.link = link
        self.profile = profile
        self.machine = BridgeMachine(
            profile,
            target=(target_system, target_component),
            link_loss_heartbeats=link_loss_heartbeats,
            on_link_recovery=on_link_recovery,
        )
        self.clock = clock
        self.on_statustext = on_statustext
        self._command_input = self.DeclareVectorInputPort(profile.input_name, profile.input_size)
        self._controller_ok = self.DeclareVectorInputPort("controller_ok", 1)
        self._land = self.DeclareVectorInputPort("land", 1) if profile.land_input else None
        self._vehicle = self.DeclareAbstractState(AbstractValue.Make(VehicleState()))

        def timed(event, handler):
            return handler if step_timer is None else step_timer.timed(event, handler)

        receive_period = check_positive("receive_period", receive_period)
        setpoint_period = 1.0 / check_positive("setpoint_rate", setpoint_rate)
        self.DeclarePeriodicUnrestrictedUpdateEvent(
            receive_period, 0.0, timed("receive", self._receive)
        )
        self.DeclarePeriodicPublishEvent(receive_period, 0.0, timed("requests", self._send_outbox))
        self.DeclarePeriodicPublishEvent(
            setpoint_period, 0.0, timed("setpoint", self._send_setpoint)
        )
        self.DeclarePeriodicPublishEvent(1.0, 0.0, timed("heartbeat", self._send_heartbeat))
        ticket = {self.abstract_state_ticket(self._vehicle)}
        self.DeclareVectorOutputPort(
            profile.output_name,
            profile.output_size,
            lambda context, out: out.SetFromVector(profile.output(self.vehicle_state(context))),
            prerequisites_of_calc=ticket,
        )
        signing = link.signing  # configuration of the link: fixed when it is made
        self.DeclareVectorOutputPort(
            "link_status",
            len(LINK_STATUS_FIELDS),
            lambda context, out: out.SetFromVector(
                self.machine.link_status(self.vehicle_state(context), signing=signing)
            ),
            prerequisites_of_calc=ticket,
        )
        self.DeclareVectorOutputPort(
            "telemetry",
            len(TELEMETRY_FIELDS),
            lambda context, out: out.SetFromVector(self.vehicle_state(context).telemetry),
            prerequisites_of_calc=ticket,
        )
        self.DeclareVectorOutputPort(
            "active_time",
            1,
            lambda context, out: out.SetFromVector([self.vehicle_state(context).active_time]),
            prerequisites_of_calc=ticket,
        )

    def vehicle_state(self, context) -> VehicleState:
        """The machine's state in ``context`` (do not change it)."""
        return context.get_abstract_state(self._vehicle).get_value()

    # --- inputs -----------------------------------------------------------------------

    def _command(self, context) -> tuple[CommandFault, object]:
        """(fault, the command): ``controller_ok`` (when connected) at or below 0.5 is
        NOT_OK and the command is not evaluated (None)."""
        ok = self._controller_ok
        if ok.HasValue(context) and not ok.Eval(context)[0] > 0.5:
            return CommandFault.NOT_OK, None
        command = self._command_input.Eval(context)
        return command_fault(command), command

    def _landing(self, context) -> bool:
        land = self._land
        return land is not None and land.HasValue(context) and land.Eval(context)[0] > 0.5

    # --- receive (the unrestricted update) ----------------------------------------------

    def _receive(self, context, state):
        vehicle = state.get_mutable_abstract_state(self._vehicle).get_mutable_value()  # a clone
        link = self.link
        messages = link.poll()
        fault = self._command(context)[0]
        texts = self.machine.update(
            vehicle, messages, self.clock(), fault, land=self._landing(context)
        )
        vehicle.rejected_frames, vehicle.messages_lost = link.rejected, link.connection.mav_loss
        if self.on_statustext is not None:
            for severity, text in texts:
                self.on_statustext(severity, text)

    # --- send (publish events) --------------------------------------------------------

    def _send_outbox(self, context):
        for message in self.vehicle_state(context).outbox:
            self.link.send(*message)

    def _send_setpoint(self, context):
        fault, command = self._command(context)
        message = self.machine.setpoint(self.vehicle_state(context), command, fault, self.clock())
        if message is not None:
            self.link.send(*message)

    def _send_heartbeat(self, context):
        if (message := self.machine.heartbeat(self._command(context)[0])) is not None:
            self.link.send(*message)

    def idle(self, context):
        """What a paced loop calls while it waits for its next tick
        (``Session.idle``): parse what arrives (:meth:`MavlinkLink.prefetch`), and
        rehearse the step — the update on a scratch copy of the state, the setpoint
        evaluated and encoded; nothing is sent and the state does not change — so
        that the tick finds that code in cache. Inputs are evaluated at the time of
        the last step, where their values are cached.

        On this 2-core VM code left alone for 10 ms runs ~15x slower (a pack: 90 µs
        instead of 5), and the bridge step measured 220 µs without the rehearsal."""
        self.link.prefetch()
        fault, command = self._command(context)
        now = self.clock()
        scratch = deepcopy(self.vehicle_state(context))
        self.machine.update(scratch, (), now, fault, land=self._landing(context))
        message = self.machine.setpoint(self.vehicle_state(context), command, fault, now)
        if message is not None:
            self.link.encode(*message)


class RoverBridge(MavlinkBridge):
    """ArduPilot Rover in GUIDED, with the ``Unicycle`` plant's ports
    (:class:`~modelfirst.hw.rover.RoverProfile`; ``options``: :class:`MavlinkBridge`'s)."""

    def __init__(self, link: MavlinkLink, **options):
        super().__init__(link, RoverProfile(), **options)


class CopterBridge(MavlinkBridge):
    """A multicopter with the ``MulticopterVelocity`` (or ``Multicopter``) ports
    (:class:`~modelfirst.hw.copter.CopterProfile`: ``autopilot``, ``control``,
    ``takeoff_altitude`` [m], ``max_thrust`` [N], default the ``Multicopter`` model's,
    ``prestream_time`` [s], PX4 only; ``options``: :class:`MavlinkBridge`'s)."""

    def __init__(
        self,
        link: MavlinkLink,
        *,
        autopilot: str = CopterProfile.autopilot,
        control: str = CopterProfile.control,
        takeoff_altitude: float = CopterProfile.takeoff_altitude,
        max_thrust: float = Multicopter().max_thrust,
        prestream_time: float = CopterProfile.prestream_time,
        **options,
    ):
        profile = CopterProfile(
            autopilot=autopilot,
            control=control,
            takeoff_altitude=takeoff_altitude,
            max_thrust=max_thrust,
            prestream_time=prestream_time,
        )
        super().__init__(link, profile, **options)


class MotorBridge(MavlinkBridge):
    """A motor board with the ``DcMotor`` plant's ports, voltage in, speed out
    (:class:`~modelfirst.hw.motor.MotorProfile`; ``options``: :class:`MavlinkBridge`'s)."""

    def __init__(self, link: MavlinkLink, **options):
        super().__init__(link, MotorProfile(), **options)
