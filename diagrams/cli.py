"""The ``modelfirst`` command line: list, run, plan, analyze, hw, simboard, bench."""

from __future__ import annotations

import argparse
import contextlib
import json
import signal
import sys

from modelfirst.diagrams.catalog import BENCHMARKS
from modelfirst.diagrams.registry import scenarios

# Only what `--help` and `list` need is imported here: the commands import Drake when they run.


def _number(value):
    return f"{value:.6g}" if isinstance(value, float) else value


def _print_run(payload):
    print(f"{payload['scenario']}: {payload['description']}")
    for key, value in payload["metrics"].items():
        print(f"  {key:32s} {_number(value)}")


def _print_analysis(payload):
    print(f"{payload['scenario']}: stable={payload['stable']}")
    for pole in payload["poles"]:
        print(
            f"  pole {pole['re']:+.4g} {pole['im']:+.4g}j  ζ={_number(pole['damping'])}  "
            f"ω_n={_number(pole['natural_frequency'])}"
        )
    print(f"  controllable={payload['controllable']} observable={payload['observable']}")
    if "margins" in payload:
        m = payload["margins"]
        print(
            f"  margins: gain {_number(m['gain_db'])} dB, phase {_number(m['phase_deg'])} deg, "
            f"delay {_number(m['delay_s'])} s"
        )
    if "roa" in payload:
        sos, sampled = payload["roa"]["sos"], payload["roa"]["sampled"]
        low, high = sampled["confidence_interval"]
        print(
            f"  SOS set: half-widths {[round(w, 4) for w in sos['half_widths']]} "
            f"({sos['iterations']} alternations, {sos['sos_time_s']:.1f} s); "
            f"{sos['validation_failures']} of {sos['validated_samples']} samples inside fail"
        )
        print(
            f"  sampled: {sampled['converged_fraction']:.3f} of {sampled['samples']} converge "
            f"(95 % {low:.3f}–{high:.3f}); rays + {sampled['ray_halfwidths']['plus']}"
        )
        print(f"  consistent={payload['roa']['consistent']}")


def _print_bench(payload):
    for row in payload["rows"]:
        print(row["case"])
        width = max(len(key) for key in row)
        for key, value in row.items():
            if key != "case":
                print(f"  {key:{width}s} {_number(value)}")


def _simboard(args) -> int:
    from modelfirst.hw.link import load_signing_key
    from modelfirst.hw.simboard import BOARDS, Faults
    from modelfirst.systems.validation import check_positive

    if args.vehicle not in BOARDS:
        raise ValueError(f"unknown vehicle {args.vehicle!r}; valid: {', '.join(BOARDS)}")
    scheme, _, address = args.listen.partition(":")
    if scheme != "udp" or not address:
        raise ValueError(f"--listen expects udp:HOST:PORT; found {args.listen!r}")
    key = load_signing_key(args.signing_key) if args.signing_key else None
    options = {"autopilot": args.autopilot} if args.vehicle == "copter" else {}
    navigation = ("position_delay", "gcs_failsafe")
    takes = {  # the board options of each vehicle (a flag not given is None)
        "rover": (*navigation, "steering", "wheelbase", "steering_max"),
        "copter": (*navigation, "rtl_altitude"),
        "motor": (),
    }
    names = (*navigation, "rtl_altitude", "steering", "wheelbase", "steering_max")
    flag = {name: "--" + name.replace("_", "-") for name in names}
    for name in names:
        if (value := getattr(args, name)) is None:
            continue
        if name not in takes[args.vehicle]:
            owners = " / ".join(vehicle for vehicle, taken in takes.items() if name in taken)
            raise ValueError(f"{flag[name]} is a {owners} option; found --vehicle {args.vehicle}")
        options[name] = value
    for name in ("wheelbase", "steering_max"):
        if name in options and options.get("steering") != "car":
            found = options.get("steering", "skid")
            raise ValueError(f"{flag[name]} needs --steering car; found --steering {found}")
    check_positive("--blackout-for", args.blackout_for)
    if args.blackout_at is not None:
        check_positive("--blackout-at", args.blackout_at, allow_zero=True)
    faults = Faults(
        drop_rate=args.drop_rate,
        latency=args.latency,
        frozen=args.frozen,
        garbage=args.garbage,
        deny_arming=args.deny_arming,
    )
    board = BOARDS[args.vehicle](
        f"udpin:{address}",
        signing_key=key,
        require_signing=key is not None,
        faults=faults,
        **options,
    )
    print(f"simulated {args.vehicle} listening on {address} (Ctrl-C to stop)", file=sys.stderr)
    try:
        board.serve(
            args.duration,
            reboot_at=args.reboot_at,
            blackout_at=args.blackout_at,
            blackout_for=args.blackout_for,
        )
    except KeyboardInterrupt:
        pass
    finally:
        board.link.close()
    return 0


def _parser():
    parser = argparse.ArgumentParser(prog="modelfirst", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    p_list = sub.add_parser("list", help="list the scenarios")
    p_list.add_argument("--json", action="store_true", help="one JSON array on stdout")
    for name, text in (
        ("run", "simulate a scenario"),
        ("plan", "run a planning scenario (JSON includes the path)"),
        ("analyze", "analyse a scenario's loop"),
    ):
        p = sub.add_parser(name, help=text)
        p.add_argument("name")
        p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a parameter")
        p.add_argument("--json", action="store_true", help="one JSON object on stdout")
        p.add_argument(
            "--out",
            metavar="DIR",
            help="write report.html and result.json there (with arrays.npz, the logs, and "
            "replay.html, the Meshcat replay, where the scenario has them)",
        )
        if name in ("run", "plan"):
            p.add_argument(
                "--meshcat", action="store_true", help="serve Meshcat live (prints the URL)"
            )
        if name == "analyze":
            p.add_argument(
                "--roa",
                action="store_true",
                help="regions of attraction: the SOS certificate and the sampled basin",
            )
            p.add_argument(
                "--samples", type=int, default=2000, help="--roa: sampled initial states"
            )
            p.add_argument(
                "--executor",
                default="process",
                metavar="SPEC",
                help="--roa: serial, process[=N], dask[=N] or dask=tcp://HOST:PORT",
            )
    p_hw = sub.add_parser("hw", help="run a scenario through the MAVLink bridge (real time)")
    p_hw.add_argument("name")
    p_hw.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a parameter")
    p_hw.add_argument(
        "--connect", metavar="URL", help="mavutil URL (default: start the simulated board)"
    )
    p_hw.add_argument("--duration", type=float, help="seconds")
    p_hw.add_argument("--signing-key", metavar="FILE", help="MAVLink 2 signing passphrase file")
    p_hw.add_argument(
        "--board-fault",
        action="append",
        default=[],
        metavar="NAME[=VALUE]",
        help="a simboard fault option for the simulated board (drop-rate=0.2, reboot-at=8, ...)",
    )
    p_hw.add_argument(
        "--on-link-recovery",
        default="hold",
        choices=("hold", "resume"),
        help="after a link loss in ACTIVE: hold (brake, wait for the end) or resume",
    )
    p_hw.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p_hw.add_argument("--out", metavar="DIR", help="report, session.tlog and arrays.npz")
    p_board = sub.add_parser(
        "simboard",
        help="serve a simulated MAVLink board (loopback)",
        description="Serve a simulated autopilot or motor board over UDP, in real time "
        "(what each vehicle does: modelfirst.hw.simboard).",
    )
    p_board.add_argument("--vehicle", default="rover", help="rover, copter or motor")
    p_board.add_argument(
        "--autopilot", default="ardupilot", help="copter only: ardupilot (GUIDED) or px4"
    )
    p_board.add_argument("--listen", default="udp:127.0.0.1:14550", metavar="udp:HOST:PORT")
    p_board.add_argument(
        "--signing-key", metavar="FILE", help="require MAVLink 2 signing with this key"
    )
    p_board.add_argument(
        "--duration", type=float, default=None, help="seconds (default: until Ctrl-C)"
    )
    faults = p_board.add_argument_group("fault injection")
    faults.add_argument("--drop-rate", type=float, default=0.0, help="fraction of messages lost")
    faults.add_argument("--latency", type=float, default=0.0, help="seconds added per message")
    faults.add_argument(
        "--garbage", type=float, default=0.0, help="probability of 16 random bytes per message"
    )
    faults.add_argument("--frozen", action="store_true", help="telemetry never updates")
    faults.add_argument("--deny-arming", action="store_true", help="every pre-arm check fails")
    faults.add_argument("--reboot-at", type=float, metavar="S", help="reboot once after S seconds")
    faults.add_argument(
        "--blackout-at", type=float, metavar="S", help="a radio blackout once after S seconds"
    )
    faults.add_argument(
        "--blackout-for", type=float, default=4.5, metavar="S", help="its length (4.5 s)"
    )
    autopilot = p_board.add_argument_group("autopilot behaviour (rover, copter)")
    autopilot.add_argument(
        "--position-delay",
        type=float,
        metavar="S",
        help="no position estimate for S seconds after boot and after a reboot: arming "
        "denied ('PreArm: Need Position Estimate'), no position streamed (default 0)",
    )
    autopilot.add_argument(
        "--gcs-failsafe",
        metavar="ACTION",
        help="when GCS heartbeats stop (5 s; PX4 10 s) while armed in GUIDED/OFFBOARD: "
        "rover hold (default), rtl or none; copter land (ArduPilot default), rtl or none "
        "(PX4 default)",
    )
    autopilot.add_argument(
        "--rtl-altitude",
        type=float,
        metavar="M",
        help="copter: height RTL climbs to before returning home (default 5)",
    )
    autopilot.add_argument(
        "--steering",
        help="rover: skid (default; turns on the spot) or car (Ackermann: |yaw rate| <= "
        "|speed| / minimum turning radius)",
    )
    autopilot.add_argument(
        "--wheelbase", type=float, metavar="M", help="rover --steering car: L (default 0.3)"
    )
    autopilot.add_argument(
        "--steering-max",
        type=float,
        metavar="RAD",
        help="rover --steering car: maximum steering angle in radians (default 0.5236, 30 deg)",
    )
    p_bench = sub.add_parser("bench", help="run a benchmark (medians, same-run baseline)")
    p_bench.add_argument("name", help=f"one of: {', '.join(BENCHMARKS)}")
    p_bench.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p_bench.add_argument("--out", metavar="DIR", help="write report.html and result.json there")
    return parser


@contextlib.contextmanager
def _signals_interrupt():
    """SIGINT and SIGTERM (``kill``, a service manager's stop) end a hardware session as
    Ctrl-C does — safe stop sent, logs and report kept — even where SIGINT is ignored
    (a job started in the background by a script). The handlers are restored after."""

    def interrupt(signum, frame):
        raise KeyboardInterrupt

    previous = {sig: signal.signal(sig, interrupt) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    try:
        if args.command == "list":
            table = [
                {
                    "name": s.name,
                    "description": s.description,
                    "parameters": dict(s.parameters),
                    "metrics": list(s.metrics),
                    "analyze": s.analyze,
                }
                for s in scenarios().values()
            ]
            if args.json:
                from modelfirst.analysis.report import to_jsonable  # numpy: only for JSON

                print(json.dumps(to_jsonable(table)))
            else:
                for row in table:
                    print(f"{row['name']:24s} {row['description']}")
            return 0
        if args.command == "simboard":
            return _simboard(args)
        from modelfirst.diagrams.commands import (
            analyze_command,
            bench_command,
            hw_command,
            run_command,
        )

        if args.command == "hw":
            with _signals_interrupt():
                payload, _ = hw_command(
                    args.name,
                    args.set,
                    connect=args.connect,
                    duration=args.duration,
                    out=args.out,
                    signing_key_file=args.signing_key,
                    faults=args.board_fault,
                    on_link_recovery=args.on_link_recovery,
                )
            printer = _print_run
        elif args.command in ("run", "plan"):
            kind = "plan" if args.command == "plan" else None
            payload, _ = run_command(
                args.name, args.set, meshcat=args.meshcat, out=args.out, kind=kind
            )
            printer = _print_run
        elif args.command == "analyze":
            payload, _ = analyze_command(
                args.name,
                args.set,
                out=args.out,
                roa=args.roa,
                samples=args.samples,
                executor=args.executor,
            )
            printer = _print_analysis
        else:
            payload, _ = bench_command(args.name, out=args.out)
            printer = _print_bench
    except ValueError as error:
        print(f"modelfirst: error: {error}", file=sys.stderr)
        return 2
    except RuntimeError as error:
        from modelfirst.hw.session import SessionError

        if not isinstance(error, SessionError):
            raise
        print(f"modelfirst: session failed: {error}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:  # outside a paced run (start-up, a report being written)
        print("modelfirst: interrupted", file=sys.stderr)
        return 130
    if args.json:
        print(json.dumps(payload))
    else:
        printer(payload)
        if payload.get("report"):
            print(f"report: {payload['report']}")
    if args.command in ("run", "plan") and args.meshcat and sys.stdin.isatty():
        input("Meshcat is serving; press Enter to exit. ")
    if payload.get("failed"):  # a hardware session that did not end as it must
        print(f"modelfirst: session failed: {payload['failed']}", file=sys.stderr)
        return 1
    return 130 if payload.get("interrupted_at_s") is not None else 0  # 128 + SIGINT


if __name__ == "__main__":
    sys.exit(main())
