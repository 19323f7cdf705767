"""The ``modelfirst`` command line: ``list`` and ``run`` (more commands per issue)."""

from __future__ import annotations

import argparse
import json
import sys

from analysis.report import to_jsonable, write_report
from diagrams.benchmarks import benchmarks, get_benchmark
from diagrams.registry import get_scenario, scenarios
from diagrams.session import cli_session


def _overrides(pairs) -> dict[str, str]:
    out = {}
    for pair in pairs or ():
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise ValueError(f"--set expects key=value; found {pair!r}")
        out[key.strip()] = value.strip()
    return out


def run_command(name, pairs, *, meshcat=False, out=None):
    """Run a scenario as the CLI does; returns (payload, report path or None)."""
    scenario = get_scenario(name)
    session = cli_session(meshcat=meshcat or out is not None)
    if meshcat:
        print(f"Meshcat: {session.meshcat.web_url()}", file=sys.stderr)
    if session.meshcat is not None:
        session.meshcat.StartRecording(frames_per_second=32.0)
    params, result = scenario.run(_overrides(pairs), session=session)
    payload = {
        "scenario": scenario.name,
        "description": scenario.description,
        "parameters": params,
        "metrics": result.metrics,
        **result.data,
    }
    report = None
    if out is not None:
        replay = None
        if session.meshcat is not None:
            session.meshcat.StopRecording()
            session.meshcat.PublishRecording()
            replay = session.meshcat.StaticHtml()
        report = write_report(out, payload, result.figures, replay)
        payload["report"] = str(report)
    return to_jsonable(payload), report


def analyze_command(name, pairs, *, out=None):
    """``modelfirst analyze``: the loop report of a scenario; returns (payload, report)."""
    import numpy as np

    from analysis.loops import analyze, critical_delay
    from analysis.plots import bode_nyquist, closed_loop_response, pole_map, response_figure
    from analysis.response import step_metrics

    scenario = get_scenario(name)
    if scenario.loop is None:
        with_loops = [s.name for s in scenarios().values() if s.loop is not None]
        raise ValueError(f"scenario {name!r} defines no loop; valid: {', '.join(with_loops)}")
    params = scenario.resolve(_overrides(pairs))
    from types import SimpleNamespace

    result, loop = analyze(scenario.loop(SimpleNamespace(**params)))
    payload = {"scenario": scenario.name, "description": scenario.description, "parameters": params}
    payload.update(result)
    figures = {
        "Pole map": pole_map(
            result["poles"], result["period_s"], open_loop=result["open_loop_poles"]
        )
    }
    if loop is not None:
        A_cl, B_r, C_cl = loop.closed_loop()
        x0 = None
        if B_r is None:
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
        if loop.period is not None:
            d, _ = critical_delay(loop)
            payload["critical_delay_s"] = d * loop.period if d is not None else None
    report = None
    if out is not None:
        report = write_report(out, payload, figures)
        payload["report"] = str(report)
    return to_jsonable(payload), report


def _analysis_text(payload) -> str:
    lines = [f"{payload['scenario']}: stable={payload['stable']}"]
    for pole in payload["poles"]:
        lines.append(
            f"  pole {pole['re']:+.4g} {pole['im']:+.4g}j  ζ={pole['damping']}  "
            f"ω_n={pole['natural_frequency']}"
        )
    lines.append(f"  controllable={payload['controllable']} observable={payload['observable']}")
    if "margins" in payload:
        m = payload["margins"]
        lines.append(
            f"  margins: gain {m['gain_db']} dB, phase {m['phase_deg']} deg, delay {m['delay_s']} s"
        )
    if payload.get("report"):
        lines.append(f"report: {payload['report']}")
    return "\n".join(lines)


def _print_human(payload):
    print(f"{payload['scenario']}: {payload['description']}")
    for key, value in payload["metrics"].items():
        shown = f"{value:.6g}" if isinstance(value, float) else value
        print(f"  {key:32s} {shown}")
    if payload.get("report"):
        print(f"report: {payload['report']}")


def _bench(args) -> int:
    payload = to_jsonable(get_benchmark(args.name)(cli_session(meshcat=False)))
    if args.out is not None:
        payload["report"] = str(
            write_report(args.out, {"scenario": f"bench {args.name}", **payload})
        )
    if args.json:
        print(json.dumps(payload))
        return 0
    for row in payload["rows"]:
        print(row.pop("case"))
        for key, value in row.items():
            shown = f"{value:.4g}" if isinstance(value, float) else value
            print(f"  {key:24s} {shown}")
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="modelfirst", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    p_list = sub.add_parser("list", help="list the scenarios")
    p_list.add_argument("--json", action="store_true", help="one JSON array on stdout")
    p_run = sub.add_parser("run", help="run a scenario")
    p_run.add_argument("name")
    p_run.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a parameter")
    p_run.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p_run.add_argument("--out", metavar="DIR", help="write report.html, result.json, replay.html")
    p_run.add_argument("--meshcat", action="store_true", help="serve Meshcat live (prints the URL)")
    p_an = sub.add_parser("analyze", help="loop analysis: poles, ranks, margins, delay")
    p_an.add_argument("name")
    p_an.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a parameter")
    p_an.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p_an.add_argument("--out", metavar="DIR", help="write report.html and result.json")
    p_bench = sub.add_parser("bench", help="run a benchmark (medians, same-run baseline)")
    p_bench.add_argument("name", help=f"one of: {', '.join(benchmarks())}")
    p_bench.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p_bench.add_argument("--out", metavar="DIR", help="write report.html and result.json")
    args = parser.parse_args(argv)

    try:
        if args.command == "list":
            table = [
                {
                    "name": s.name,
                    "description": s.description,
                    "parameters": dict(s.parameters),
                    "metrics": list(s.metrics),
                }
                for s in scenarios().values()
            ]
            if args.json:
                print(json.dumps(to_jsonable(table)))
            else:
                for row in table:
                    print(f"{row['name']:24s} {row['description']}")
            return 0
        if args.command == "bench":
            return _bench(args)
        if args.command == "analyze":
            payload, _ = analyze_command(args.name, args.set, out=args.out)
            print(json.dumps(payload) if args.json else _analysis_text(payload))
            return 0
        payload, _ = run_command(args.name, args.set, meshcat=args.meshcat, out=args.out)
    except ValueError as error:
        print(f"modelfirst: error: {error}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(payload))
    else:
        _print_human(payload)
    if args.meshcat and sys.stdin.isatty():
        input("Meshcat is serving; press Enter to exit. ")
    return 0


if __name__ == "__main__":
    sys.exit(main())
