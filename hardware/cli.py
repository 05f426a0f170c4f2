"""`regen sil` and `regen deploy`: the subcommands regen.cli adds through `add_subparsers`."""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
import time
from pathlib import Path

# classical CAN (ISO 11898-1): at most 1 Mbit/s on the bus; the usual rates are 10k to 1M
MAX_CAN_BITRATE = 1_000_000


def _fmt(x) -> str:
    if x is None:
        return "-"
    if isinstance(x, float):
        return f"{x:.4g}" if math.isfinite(x) else str(x)
    return str(x)


def _check_duration(duration: float | None) -> None:
    """--duration: None (to the drive's end, or Ctrl-C) or a finite number of seconds of at least one runner
    period (a shorter run sends no command and compares nothing)."""
    if duration is None:
        return
    from .runner import RunnerConfig

    period = RunnerConfig().period_s
    if not (math.isfinite(duration) and duration >= period):
        raise ValueError(f"--duration {duration:g}: expected a number of seconds > 0, at least one runner period "
                         f"({period:g} s)")


def _check_seed(seed: int) -> None:
    if not 0 <= seed < 2**32:
        raise ValueError(f"--seed {seed}: expected an integer in [0, 2**32 - 1]")


def _check_deploy_args(a: argparse.Namespace) -> None:
    """Every number of `regen deploy`, before the bus is opened: one line naming the flag and the value."""
    _check_duration(a.duration)
    if not 0 < a.bitrate <= MAX_CAN_BITRATE:
        raise ValueError(f"--bitrate {a.bitrate}: expected a CAN bitrate in bit/s, > 0 and at most "
                         f"{MAX_CAN_BITRATE} (classical CAN; 500000 in the car)")
    try:
        lo, hi = os.sched_get_priority_min(os.SCHED_FIFO), os.sched_get_priority_max(os.SCHED_FIFO)
    except (AttributeError, OSError):
        lo, hi = 1, 99  # Linux's SCHED_FIFO range
    if not lo <= a.priority <= hi:
        raise ValueError(f"--priority {a.priority}: expected a SCHED_FIFO priority in {lo}..{hi}")
    if a.cpu is not None:
        try:
            cpus = sorted(os.sched_getaffinity(0))
        except AttributeError:
            cpus = list(range(os.cpu_count() or 1))
        if a.cpu not in cpus:
            raise ValueError(f"--cpu {a.cpu}: not a CPU this process may run on; expected one of {cpus}")
    from vehicle.identify.cli import check_out_dir

    if a.out is None:  # every drive in a folder of its own (a suffix for a second drive in the same second)
        stamp = Path("out/deploy") / time.strftime("%Y%m%d-%H%M%S", time.gmtime())
        out, k = stamp, 1
        while out.exists():
            k += 1
            out = stamp.with_name(f"{stamp.name}-{k}")
        a.out = str(out)
    check_out_dir(a.out)
    held = [f"deploy{s}" for s in (".log", "_signals.csv", "_events.txt") if (Path(a.out) / f"deploy{s}").exists()]
    if held and not a.overwrite:
        raise ValueError(f"--out {a.out}: already holds a drive's logs ({', '.join(held)}); expected a new folder "
                         "(without --out each drive gets a new time-stamped one under out/deploy) or --overwrite")


def _check_policies(policies: list[str]) -> None:
    """Each --policy name resolves to a strategy (a model loads), or one line naming it."""
    from agents.registry import make_policy_of_flag

    from .runner import policy_name

    for pol in policies:
        make_policy_of_flag(policy_name(pol), "--policy")


def _cmd_sil(a: argparse.Namespace) -> int:
    from .faults import FAULTS, list_faults, run_fault

    _check_duration(a.duration)
    _check_seed(a.seed)

    if a.list_faults:
        rows = list_faults()
        if a.json:
            print(json.dumps(rows))
        else:
            for r in rows:
                print(f"{r['fault']:24s} {r['description']} (gate: {r['expect']})")
        return 0
    policies = [p.strip() for p in a.policy.split(",") if p.strip()]
    if not policies:
        raise ValueError("--policy: expected at least one strategy name")
    _check_policies(policies)  # every name before the first run: a bad second name would lose the first's work
    if a.inject:
        ignored = [f for f, v, d in (("--preset", a.preset, "saab-93-ehb"), ("--cycle", a.cycle, "wltc3b"),
                                     ("--duration", a.duration, None), ("--realtime", a.realtime, False),
                                     ("--interface", a.interface, "virtual"), ("--out", a.out, "out/sil"),
                                     ("--seed", a.seed, 0))
                   if v != d]
        why = ([f"one strategy, not {len(policies)}"] if len(policies) > 1 else []) + \
            ([f"{', '.join(ignored)} would be ignored: leave them out"] if ignored else [])
        if why:
            raise ValueError(f"--inject {a.inject}: runs its own stop from 25 m/s in lock step with one --policy; "
                             + "; ".join(why))
        names = sorted(FAULTS) if a.inject == "all" else [a.inject]
        for n in names:
            if n not in FAULTS:
                raise ValueError(f"--inject {n!r}: unknown fault; `regen sil --list-faults` lists {sorted(FAULTS)}")
        results = [run_fault(n, policy=a.policy) for n in names]
        if a.json:
            print(json.dumps(results[0] if len(results) == 1 else results))
        else:
            for r in results:
                print(f"{r['fault']:24s} safe state {r['safe_state']:12s} reaction {_fmt(r['reaction_periods'])} "
                      f"period(s), unsafe commands {r['unsafe_commands']}: {r['logged_reason']}")
        ok = all(r["unsafe_commands"] == 0 and r["reaction_periods"] is not None and r["reaction_periods"] <= 1
                 for r in results)
        return 0 if ok else 1
    from vehicle.identify.cli import check_out_dir

    from .sil import PARITY_KEYS, PARITY_TOLERANCE_PERCENT, run_sil

    check_out_dir(a.out)
    out_dirs = {pol: Path(a.out) / pol.replace("/", "_").replace(":", "_") for pol in policies}
    for d in out_dirs.values():  # one folder per policy below --out: none of them may be a file
        check_out_dir(d)
    out_rows = []
    for pol in policies:
        res = run_sil(pol, preset=a.preset, cycle=a.cycle, realtime=a.realtime, duration_s=a.duration,
                      seed=a.seed, out_dir=out_dirs[pol],
                      progress=not (a.json or a.quiet), interface=a.interface)
        out_rows.append(res.as_dict())
        if not a.json:
            print(f"\n{a.preset} over {res.drive}, policy {res.policy} "
                  f"({'real time' if a.realtime else 'lock step'}; gate {res.final_state}, "
                  f"unsafe commands {res.unsafe_commands})")
            print(f"  {'metric':28s} {'sil':>12s} {'env':>12s} {'diff %':>9s}")
            print(f"  {'valid (on the trace)':28s} {'yes' if res.sil.get('valid') else 'NO':>12s} "
                  f"{('yes' if res.env['valid'] else 'NO') if res.env else '-':>12s}")
            for k, v in res.sil.items():
                if isinstance(v, bool) or not isinstance(v, int | float):
                    continue
                mark = " *" if k in PARITY_KEYS else ""
                print(f"  {k:28s} {_fmt(v):>12s} {_fmt((res.env or {}).get(k)):>12s} "
                      f"{_fmt((res.difference_percent or {}).get(k)):>9s}{mark}")
            print(f"  parity (* within {PARITY_TOLERANCE_PERCENT:g} %): {'yes' if res.parity_ok() else 'NO'}; "
                  f"runner cycle p50 {res.stats['runner_cycle_p50_us']:.0f} us, p99 "
                  f"{res.stats['runner_cycle_p99_us']:.0f} us; logs: {res.files.get('frames', '-')}")
    if a.json:
        print(json.dumps(out_rows[0] if len(out_rows) == 1 else out_rows))
    return 0


def _cmd_deploy(a: argparse.Namespace) -> int:
    _check_deploy_args(a)
    _check_policies([a.policy])
    import can

    from . import rt
    from .runner import Runner

    try:
        bus = can.Bus(interface=a.interface, channel=a.channel, bitrate=a.bitrate)
    except (can.CanError, OSError, ValueError, ImportError) as e:
        raise ValueError(f"--interface {a.interface} --channel {a.channel}: cannot open the bus ({e})") from None
    stop = {"now": False}

    def on_signal(signum, frame):
        stop["now"] = True

    old = signal.signal(signal.SIGINT, on_signal)
    try:
        runner = Runner(bus, a.policy, a.preset, dry_run=a.dry_run, out_dir=a.out, stem="deploy",
                        channel=a.channel)
        if not a.json:
            print(f"regen deploy: {runner.policy.name} on {a.interface}:{a.channel} "
                  f"({'dry run: listening, nothing sent' if a.dry_run else 'SENDING'}); logs in {a.out}; "
                  "Ctrl-C stops", file=sys.stderr)
        settings = None if a.no_realtime else rt.RealtimeSettings(priority=a.priority, cpu=a.cpu)
        stats = runner.run(duration_s=a.duration, should_stop=lambda: stop["now"], realtime=settings)
        runner.close()
    finally:
        signal.signal(signal.SIGINT, old)
        bus.shutdown()
    stats.update(final_state=runner.gate.state.name.lower(), fault=runner.gate.fault_name,
                 reason=runner.gate.fault_reason, dry_run=a.dry_run,
                 files={"frames": str(runner.recorder.frames_path), "signals": str(runner.recorder.signals_path),
                        "events": str(runner.recorder.events_path)})
    if a.json:
        print(json.dumps(stats))
    else:
        for k, v in stats.items():
            print(f"  {k:24s} {v}")
    if stats["final_state"] == "fault":  # the drive ended latched in the safe state: say so in the exit status
        print(f"regen deploy: ended in FAULT {stats['fault']}: {stats['reason']}", file=sys.stderr)
        return 1
    return 0


def add_subparsers(sub) -> None:
    """Add `sil` and `deploy` to the `regen` command's subparsers."""
    s = sub.add_parser("sil", help="the hardware runner against the simulated car over CAN, next to the env")
    s.add_argument("--preset", default="saab-93-ehb", help="an EHB car preset")
    s.add_argument("--cycle", default="wltc3b", help="a drive, as for `regen simulate --cycle`")
    s.add_argument("--policy", default="proportional-0.4",
                   help="strategy name(s), comma-separated, or a saved model .zip")
    s.add_argument("--realtime", action="store_true", help="car and runner on the wall clock (else lock step)")
    s.add_argument("--interface", default="virtual", choices=("virtual", "udp_multicast"),
                   help="python-can interface between runner and simulated car")
    s.add_argument("--duration", type=float, default=None,
                   help="stop after this many seconds of the drive (> 0, at least one 0.01 s period; default: "
                        "the drive's end)")
    s.add_argument("--seed", type=int, default=0, help="env seed, 0 to 2**32 - 1")
    s.add_argument("--inject", default=None, metavar="FAULT", help="inject a fault (see --list-faults; 'all')")
    s.add_argument("--list-faults", action="store_true", help="list the injectable faults")
    s.add_argument("--out", default="out/sil")
    s.add_argument("--json", action="store_true", help="print JSON: objects sil, env, difference_percent")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=_cmd_sil)
    d = sub.add_parser("deploy", help="run a policy on the test car over CAN (see docs/hardware.md)")
    d.add_argument("--policy", required=True, help="strategy name or a saved model .zip")
    d.add_argument("--interface", default="socketcan", help="python-can interface (socketcan in the car)")
    d.add_argument("--channel", default="can0")
    d.add_argument("--bitrate", type=int, default=500_000,
                   help=f"CAN bitrate in bit/s, 1 to {MAX_CAN_BITRATE} (default 500000)")
    d.add_argument("--preset", default="saab-93-ehb")
    d.add_argument("--dry-run", action="store_true", help="listen and compute, send nothing")
    d.add_argument("--duration", type=float, default=None,
                   help="stop after this many seconds (> 0, at least one 0.01 s period; default: Ctrl-C)")
    d.add_argument("--priority", type=int, default=50, help="SCHED_FIFO priority of the loop, 1 to 99 (default 50)")
    d.add_argument("--cpu", type=int, default=None,
                   help="core to pin the loop to, one this process may run on (default: the last)")
    d.add_argument("--no-realtime", action="store_true", help="skip SCHED_FIFO, mlockall and pinning")
    d.add_argument("--out", default=None, help="folder for the frame log, signal table and events (default: a new "
                                                "out/deploy/<UTC date-time> per drive)")
    d.add_argument("--overwrite", action="store_true", help="replace the logs of a drive already in --out")
    d.add_argument("--json", action="store_true", help="print the run's statistics as JSON")
    d.set_defaults(func=_cmd_deploy)
