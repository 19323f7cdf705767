"""What the CLI commands do, as library functions returning (payload, report path).

``modelfirst.diagrams.cli`` only parses arguments and prints; tests call these directly.
"""

from __future__ import annotations

import dataclasses
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

import matplotlib.pyplot as plt
import numpy as np

from modelfirst.analysis.loops import LinearLoop, analyze, critical_delay
from modelfirst.analysis.montecarlo import make_executor
from modelfirst.analysis.plots import (
    basin_figure,
    bode_nyquist,
    boundary_trajectories,
    closed_loop_response,
    pole_map,
    response_figure,
)
from modelfirst.analysis.report import to_jsonable, write_report
from modelfirst.analysis.response import step_metrics
from modelfirst.analysis.roa import basin_report
from modelfirst.diagrams.benchmarks import get_benchmark
from modelfirst.diagrams.registry import ScenarioResult, get_scenario, scenarios
from modelfirst.systems.simulation import Session


def parse_overrides(pairs) -> dict[str, str]:
    """``["k=v", ...]`` (from ``--set``) -> ``{k: v}``."""
    out = {}
    for pair in pairs or ():
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise ValueError(f"--set expects key=value; found {pair!r}")
        out[key.strip()] = value.strip()
    return out


def cli_session(*, meshcat: bool) -> Session:
    """A session for the command line: a progress bar on stderr, Meshcat if asked."""
    from pydrake.geometry import Meshcat

    return Session(meshcat=Meshcat() if meshcat else None, progress_stream=sys.stderr)


def _finish(payload, out, figures=None, replay=None):
    report = None
    if out is not None:
        report = write_report(out, payload, figures, replay)  # closes the figures
        payload["report"] = str(report)
    else:
        for figure in (figures or {}).values():
            plt.close(figure)
    return to_jsonable(payload), report


def run_command(name, pairs=(), *, meshcat=False, out=None, kind=None):
    """``modelfirst run`` (and ``plan``, ``kind="plan"``): run a scenario, optionally
    record Meshcat and write the report."""
    scenario = get_scenario(name)
    if kind is not None and scenario.kind != kind:
        valid = [s.name for s in scenarios().values() if s.kind == kind]
        raise ValueError(f"scenario {name!r} is not a {kind} scenario; valid: {', '.join(valid)}")
    session = cli_session(meshcat=meshcat or out is not None)
    if meshcat:
        print(f"Meshcat: {session.meshcat.web_url()}", file=sys.stderr)
    if session.meshcat is not None:
        session.meshcat.StartRecording(frames_per_second=32.0)
    params, result = scenario.run(parse_overrides(pairs), session=session)
    payload = {
        "scenario": scenario.name,
        "description": scenario.description,
        "parameters": params,
        "metrics": result.metrics,
        **result.data,
    }
    replay = None
    if out is not None and session.meshcat is not None:
        session.meshcat.StopRecording()
        session.meshcat.PublishRecording()
        replay = session.meshcat.StaticHtml()
    _save_arrays(out, result.arrays)
    return _finish(payload, out, result.figures, replay)


def _save_arrays(out, arrays):
    if out is not None and arrays:
        Path(out).mkdir(parents=True, exist_ok=True)
        np.savez(Path(out) / "arrays.npz", **arrays)


def _wait_for_heartbeat(url: str, key, timeout: float = 30.0, process=None):
    """Block until the board at ``url`` answers (a process takes a second or two to
    start); give up at once if its ``process`` has exited."""
    from modelfirst.hw.link import MavlinkLink

    link = MavlinkLink(url, signing_key=key)
    deadline = time.monotonic() + timeout
    try:
        while time.monotonic() < deadline:
            if process is not None and process.poll() is not None:
                raise RuntimeError(f"the simulated board exited (code {process.returncode})")
            link.send("heartbeat", 6, 8, 0, 0, 4)
            end = time.monotonic() + 0.2
            while time.monotonic() < end:
                if any(m.get_type() == "HEARTBEAT" for m in link.poll()):
                    return
        raise RuntimeError(f"no heartbeat from the simulated board at {url} within {timeout} s")
    finally:
        link.close()


def start_simulated_board(vehicle: str, autopilot="ardupilot", signing_key_file=None, faults=()):
    """``modelfirst simboard`` as its own process on a free loopback port, once it
    answers; returns (the process, the URL to connect to). ``faults`` are simboard
    fault options without their dashes (``"drop-rate=0.2"``, ``"deny-arming"``). Its
    stderr is kept and shown if it does not come up (:class:`~modelfirst.hw.session.
    SessionError`; a board that refused its options: ``ValueError``)."""
    from modelfirst.hw.link import free_udp_port, load_signing_key
    from modelfirst.hw.session import SessionError

    port = free_udp_port()
    command = [
        sys.executable,
        "-m",
        "modelfirst.diagrams.cli",
        "simboard",
        "--vehicle",
        vehicle,
        "--autopilot",
        autopilot,
        "--listen",
        f"udp:127.0.0.1:{port}",
    ]
    if signing_key_file is not None:
        command += ["--signing-key", str(signing_key_file)]
    for fault in faults:
        name, _, value = fault.partition("=")
        command += [f"--{name}", value] if value else [f"--{name}"]
    board_log = tempfile.TemporaryFile()
    board = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=board_log)
    connect = f"udpout:127.0.0.1:{port}"
    try:
        _wait_for_heartbeat(connect, load_signing_key(signing_key_file), process=board)
    except RuntimeError as error:
        exited = board.poll() is not None  # its options were refused
        board.kill()
        board_log.seek(0)
        said = board_log.read().decode(errors="replace").strip().splitlines()
        message = f"{error}; the board process said: {said[-1] if said else 'nothing'}"
        raise (ValueError(message) if exited else SessionError(message)) from None
    except BaseException:  # Ctrl-C or SIGTERM while it starts: do not leave it running
        board.kill()
        raise
    return board, connect


def hw_command(
    name,
    pairs=(),
    *,
    connect=None,
    duration=None,
    out=None,
    signing_key_file=None,
    faults=(),
    on_link_recovery="hold",
):
    """``modelfirst hw``: a scenario through the MAVLink bridge, in real time.

    Without ``connect`` the simulated board is started as its own process
    (``modelfirst simboard``) on a free loopback port, so every session can be
    rehearsed with the timing of a real link; ``faults`` go to that board (see
    :func:`start_simulated_board`). While it runs, a status line (phase, link,
    loop rate, jitter) and the autopilot's STATUSTEXT messages go to stderr; a link
    lost in ACTIVE comes back under ``on_link_recovery`` (``"hold"``: brake and wait for
    the end; ``"resume"``; the mission's clock is paused while the link is down). At the
    end, on an error or on Ctrl-C the vehicle is stopped as its profile requires and
    the stop is confirmed by the autopilot's own messages
    (:func:`modelfirst.hw.session.safe_stop`; rover, motor: zero command, then disarm;
    copter: LAND, then the autopilot's disarm on the ground) — unless the autopilot
    had taken over (phase OVERRIDDEN): then nothing is sent and the vehicle is left to
    it. The payload says ``stop_confirmed``, ``armed_at_end`` (the autopilot's last
    heartbeat), ``stop`` (the details) and ``failed`` (why the session did not do its
    job: the stop not confirmed, the autopilot took over, ACTIVE never reached; None
    when it did). The .tlog is flushed message by message, so it survives an
    interruption.
    """
    from modelfirst.hw.link import MavlinkLink, load_signing_key
    from modelfirst.hw.machine import Phase
    from modelfirst.hw.session import HardwareLink, end_session, never_active, vehicle_profile

    scenario = get_scenario(name)
    if scenario.kind != "hw":
        valid = [s.name for s in scenarios().values() if s.kind == "hw"]
        raise ValueError(f"scenario {name!r} is not a hardware scenario; valid: {', '.join(valid)}")
    key = load_signing_key(signing_key_file)
    overrides = parse_overrides(pairs)
    if duration is not None:
        overrides["duration"] = str(duration)
    resolved = scenario.resolve(overrides)  # bad overrides fail here, before a board starts
    autopilot = resolved.get("autopilot", "ardupilot")
    profile = vehicle_profile(scenario.vehicle, autopilot)  # for the safe stop
    tlog = str(Path(out) / "session.tlog") if out is not None else None
    hardware = HardwareLink(connect or "", key, tlog, on_link_recovery)  # checked before a board
    board = None
    if connect is None:  # rehearse: the simulated board in its own process
        options = [f"{name.replace('_', '-')}={resolved[name]}" for name in scenario.board_options]
        board, connect = start_simulated_board(
            scenario.vehicle, autopilot, signing_key_file, [*options, *faults]
        )
    elif faults:
        raise ValueError("--board-fault needs the simulated board (no --connect)")
    session = cli_session(meshcat=False)
    session.hardware = dataclasses.replace(hardware, url=connect)
    try:
        params, result = scenario.run(overrides, session=session)
    except KeyboardInterrupt:  # outside the paced loop (building, reporting): still a report
        params, result = resolved, ScenarioResult({})
        context = session.root_context
        session.interrupted_at = context.get_time() if context is not None else 0.0
    finally:  # normal end, failure or Ctrl-C: leave the vehicle stopped (or landing)
        vehicle = None  # the bridge's state, wherever the scenario stopped (None: not built)
        if session.bridge_state is not None and session.root_context is not None:
            vehicle = session.bridge_state(session.root_context)
        stop = end_session(session.link or MavlinkLink(connect, signing_key=key), profile, vehicle)
        print(f"stop: {stop.reason} ({stop.elapsed_s:.1f} s)", file=sys.stderr, flush=True)
        log = session.link.log if session.link is not None else None
        if log is not None and log.errors:
            print(f"tlog: {log.errors} frames not logged ({log.error})", file=sys.stderr)
        if board is not None:
            board.terminate()
            board.wait(timeout=10)
    if stop.left_to_autopilot:
        failed = stop.reason
    elif not stop.confirmed:
        failed = f"stop not confirmed: {stop.reason}"
    elif vehicle is not None and vehicle.phase == Phase.HOLD:
        failed = "held after a link loss (--on-link-recovery hold): the mission did not finish"
    else:
        failed = never_active(vehicle)
    payload = {
        "scenario": scenario.name,
        "description": scenario.description,
        "parameters": params,
        "metrics": result.metrics,
        **result.data,
        "connection": connect,
        "simulated_board": board is not None,
        "interrupted_at_s": session.interrupted_at,  # Ctrl-C: what ran is reported
        "stop_confirmed": stop.confirmed,
        "armed_at_end": stop.armed_at_end,
        "stop": stop.as_dict(),
        "failed": failed,
    }
    _save_arrays(out, result.arrays)
    return _finish(payload, out, result.figures)


def analyze_command(name, pairs=(), *, out=None, roa=False, samples=2000, executor="process"):
    """``modelfirst analyze``: poles, PBH ranks, margins, response and delay of a loop; with
    ``roa``, its regions of attraction (:func:`roa_section`)."""
    scenario = get_scenario(name)
    if not scenario.analyze:
        with_loops = [s.name for s in scenarios().values() if s.analyze]
        raise ValueError(f"scenario {name!r} defines no loop; valid: {', '.join(with_loops)}")
    if roa and not scenario.has_roa:
        with_roa = [s.name for s in scenarios().values() if s.has_roa]
        raise ValueError(
            f"scenario {name!r} defines no region-of-attraction loop; valid: {', '.join(with_roa)}"
        )
    params = scenario.resolve(parse_overrides(pairs))
    result, loop = analyze(scenario.loop(SimpleNamespace(**params)))
    payload = {"scenario": scenario.name, "description": scenario.description, "parameters": params}
    payload.update(result)
    figures = {
        "Pole map": pole_map(
            result["poles"], result["period_s"], open_loop=result["open_loop_poles"]
        )
    }
    A_cl, B_r, C_cl = loop.closed_loop()
    x0 = None
    if B_r is None:  # a regulator or an observer: response to an initial offset
        x0 = np.zeros(A_cl.shape[0])
        x0[loop.output_index] = 0.1
    t, y = closed_loop_response(A_cl, B_r, C_cl, loop.period, loop.output_index, x0)
    figures["Closed-loop response"] = response_figure(t, y, step=B_r is not None)
    if B_r is not None and result["stable"] and abs(y[-1]) > 1e-12:
        payload["step"] = step_metrics(t, y, 1.0).as_dict()
    if "margins" in result:
        figures["Loop transfer L (broken at the plant input)"] = bode_nyquist(
            *loop.loop_transfer(), loop.period
        )
    if isinstance(loop, LinearLoop) and loop.period is not None:
        d, _ = critical_delay(loop)
        payload["critical_delay_s"] = d * loop.period if d is not None else None
    if roa:
        spec = scenario.roa(SimpleNamespace(**params))
        session = cli_session(meshcat=False)
        payload["roa"], roa_figures = roa_section(spec, samples, executor, session)
        figures.update(roa_figures)
    return _finish(payload, out, figures)


def roa_section(spec, samples: int, executor: str, session: Session) -> tuple[dict, dict]:
    """The ``roa`` part of ``analyze --roa`` for a ``RoaSpec``: the JSON block of
    :func:`~modelfirst.analysis.roa.basin_report` and its figures (the basin slice with
    the SOS set, the rays, trajectories from just inside and outside the basin's edge
    along the slice's first axis)."""
    with make_executor(executor) as pool:
        report = basin_report(spec, samples=samples, executor=pool, progress=session.progress)
    names = spec.names or tuple(f"x{i}" for i in range(len(spec.law.x_op)))
    axis = spec.slice_axes[0]
    edge = report["sampled"]["ray_halfwidths"]["plus"][axis]
    starts = np.tile(spec.law.x_op, (2, 1))
    starts[:, axis] += [0.97 * edge, 1.03 * edge]
    t, paths = spec.trajectories(starts)
    labels = [f"{names[axis]} edge × 0.97 (inside)", f"{names[axis]} edge × 1.03 (outside)"]
    edge_figure = boundary_trajectories(t, paths, axis, spec.law.x_op[axis], names[axis], labels)
    figures = {
        "Basin of attraction: SOS certificate over the sampled basin": basin_figure(report, names),
        "Trajectories from the basin's edge": edge_figure,
    }
    block = {key: report[key] for key in ("sos", "sampled", "consistent")}
    return block, figures


def bench_command(name, *, out=None):
    """``modelfirst bench``: timings with a same-run baseline."""
    payload = get_benchmark(name)(cli_session(meshcat=False))
    return _finish({"scenario": f"bench {name}", **payload}, out)
