"""Hardware sessions: the same scenario on the simulated plant or, with
``modelfirst hw``, on a MAVLink board (the simulated board by default)."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput

from diagrams.builders import LOG_PERIOD
from diagrams.registry import ScenarioResult, register
from hw.bridge import RoverBridge
from hw.link import MavlinkLink
from hw.probe import WallClockProbe, jitter_stats
from systems.controllers.waypoints import WaypointFollower
from systems.plants import Plant, Unicycle


@register(
    "rover-square",
    description=(
        "Drive a square with the waypoint follower: on the Unicycle plant with `run`, or "
        "through the rover bridge with `modelfirst hw rover-square` (the same ports)."
    ),
    metrics=("corners_reached", "max_corner_error_m", "distance_m"),
    kind="hw",
    duration=16.0,
    side=1.0,
    v_max=0.3,
)
def rover_square(p, session):
    corners = np.array([[p.side, 0.0], [p.side, p.side], [0.0, p.side], [0.0, 0.0]])
    follower = WaypointFollower(corners, v_max=p.v_max)
    builder = DiagramBuilder()
    block = builder.AddSystem(follower)
    stamps: list = []
    if session.hardware is None:
        vehicle = builder.AddSystem(Plant(Unicycle()))
        vehicle_input = vehicle.get_input_port()
    else:
        link = MavlinkLink(
            session.hardware.url,
            signing_key=session.hardware.signing_key,
            log=session.hardware.tlog,
        )
        vehicle = builder.AddSystem(RoverBridge(link))
        vehicle_input = vehicle.GetInputPort("command")
        builder.AddSystem(WallClockProbe(stamps, period=0.01))
    builder.Connect(vehicle.GetOutputPort("pose"), block.GetInputPort("pose"))
    builder.Connect(block.GetOutputPort("command"), vehicle_input)
    poses = LogVectorOutput(vehicle.GetOutputPort("pose"), builder, LOG_PERIOD)
    commands = LogVectorOutput(block.GetOutputPort("command"), builder, LOG_PERIOD)
    status = None
    if session.hardware is not None:
        status = LogVectorOutput(vehicle.GetOutputPort("link_status"), builder, 0.25)
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    session.simulate(
        diagram, context, p.duration, label="rover-square", realtime=session.hardware is not None
    )
    t, pose = poses.FindLog(context).sample_times(), poses.FindLog(context).data().T
    command = commands.FindLog(context).data().T
    reached = [float(np.min(np.linalg.norm(pose[:, :2] - c, axis=1))) for c in corners]
    metrics = {
        "corners_reached": int(sum(d <= 0.1 for d in reached)),
        "max_corner_error_m": max(reached),
        "distance_m": float(np.linalg.norm(np.diff(pose[:, :2], axis=0), axis=1).sum()),
    }
    figures = {}
    fig, (ax_xy, ax_u) = plt.subplots(1, 2, figsize=(11, 4.5))
    ax_xy.plot(*np.vstack([[0, 0], corners]).T, "k--o", label="square")
    ax_xy.plot(pose[:, 0], pose[:, 1], label="pose")
    ax_xy.set(xlabel="x [m]", ylabel="y [m]", title="Tracked path")
    ax_xy.set_aspect("equal")
    ax_xy.legend()
    ax_u.plot(t, command[:, 0], label="v commanded [m/s]")
    ax_u.plot(t, command[:, 1], label="ω commanded [rad/s]")
    ax_u.set(xlabel="t [s]", title="Commands")
    ax_u.legend()
    figures["Tracked vs commanded"] = fig
    arrays = {"t": t, "pose": pose, "command": command}
    if session.hardware is not None:
        link_status = status.FindLog(context).data().T
        metrics.update(jitter_stats(stamps, 0.01))
        metrics["link_losses"] = int(np.count_nonzero(np.diff(link_status[:, 6]) > 0))
        metrics["armed_at_end"] = bool(link_status[-1, 1])
        dt = np.diff(stamps) * 1e3
        fig_t, ax_t = plt.subplots(figsize=(6, 3.5))
        ax_t.hist(dt, bins=50)
        ax_t.set(xlabel="loop period [ms]", ylabel="count", title="100 Hz loop timing (wall clock)")
        figures["Timing histogram"] = fig_t
        arrays["link_status"] = link_status
        arrays["loop_stamps"] = np.asarray(stamps)
    return ScenarioResult(metrics, figures, arrays=arrays)
