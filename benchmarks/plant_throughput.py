"""Physics steps per second of the batched plant over WLTC, next to gymnasium's CartPole-v1.

Measures, in one process:

* plant, N = 1, chunks of 1000 physics steps (and chunks of 100: the 0.1 s control period hosts use);
* plant, N = --n-large (default 4096), chunks of 100 physics steps, twice: "staggered" (env i starts
  i/N of the way into the cycle, so the batch samples all of WLTC; this is the headline N-large figure)
  and "from 0 s" (every env at the cycle start; WLTC 3b stands still for its first 11.1 s);
* CartPole-v1, one env from gym.make, random actions from a pre-generated array, reset on termination
  or truncation;
* CartPole-v1 native vector env (gym.make_vec, vectorization_mode="vector_entry_point") at N = --n-large,
  batched random actions (it autoresets itself).

A "physics step" is an env-step: N envs advanced one 1 ms step count N. Every case is warmed up first
(the plant's numba kernels compile on first use, from the on-disk cache afterwards), then timed over
--repeats repeats; the figure reported is the BEST repeat (the median is shown next to it). Plant repeats
each start from plant.reset(...) (not timed), so every repeat advances over the same stretch of the cycle.
The machine may be shared: each repeat also records how many cores OTHER processes kept busy meanwhile
(/proc/stat minus this process), shown as "others"; a repeat that others took more than 0.2 of a core
from (others > nproc - cores the case uses + 0.2) is re-run (up to 2 x --repeats runs), and each repeat
first waits for a quiet half second (up to --wait-quiet s in all per case).

Progress goes to stderr; the table and, as the LAST line, one JSON object go to stdout.

    .venv/bin/python benchmarks/plant_throughput.py            # full run (~2 min on 2 cores; +45 s to compile)
    .venv/bin/python benchmarks/plant_throughput.py --quick    # smoke test (seconds)
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:  # run as a script from anywhere (appended: PYTHONPATH can pick another tree)
    sys.path.append(str(REPO))

CYCLE = "wltc3b"
PRESET = "saab-93-ehb"
OVERRIDES: dict[str, object] = {}  # --set KEY=VALUE: dotted preset parameters (e.g. abs.enabled=no)
TARGETS = {"plant_n1_steps_per_s": 200_000.0, "plant_nlarge_steps_per_s": 3_000_000.0}


def progress(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


@dataclass
class Case:
    key: str
    label: str
    n_envs: int
    steps_per_env: int
    chunk: int | None
    threads: int = 1  # cores the case needs (all numba threads for the plant, whatever N)
    times_s: list[float] = field(default_factory=list)
    others_cores: list[float] = field(default_factory=list)  # CPU used by other processes, in cores

    @property
    def env_steps(self) -> int:
        return self.n_envs * self.steps_per_env

    @property
    def i_best(self) -> int:
        return int(np.argmin(self.times_s))

    @property
    def best(self) -> float:
        return self.env_steps / self.times_s[self.i_best]

    @property
    def spare_cores(self) -> float:
        """Cores other processes may use without taking one from this case."""
        return max((os.cpu_count() or 1) - self.threads, 0)

    def disturbed(self, others_cores: float) -> bool:
        return others_cores > self.spare_cores + BUSY_CORES

    @property
    def median(self) -> float:
        """Median over the quiet runs (all runs if none was quiet)."""
        quiet = [t for t, o in zip(self.times_s, self.others_cores, strict=True) if not self.disturbed(o)]
        return self.env_steps / statistics.median(quiet or self.times_s)


_CLK_TCK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def _cpu_s() -> tuple[float, float]:
    """(busy CPU seconds of the whole machine, CPU seconds of this process); machine -1 if unknown."""
    t = os.times()
    try:
        with open("/proc/stat") as f:
            v = [int(x) for x in f.readline().split()[1:]]
        busy = (sum(v[:8]) - v[3] - v[4]) / _CLK_TCK  # all but idle and iowait
    except (OSError, ValueError, IndexError):
        busy = -1.0
    return busy, t.user + t.system


BUSY_CORES = 0.2  # a repeat that others took more than this from is re-run (see --wait-quiet)
WARMUP_MIN_S = 0.5  # plant warm-up: at least this long as well as the given steps
WAIT_QUIET_S = 60.0  # per-case budget for waiting, set from --wait-quiet


def others_busy_cores(window_s: float = 0.5) -> float:
    """Cores kept busy by other processes over the next window_s seconds (this one sleeps)."""
    b0, s0 = _cpu_s()
    time.sleep(window_s)
    b1, s1 = _cpu_s()
    return max((b1 - b0) - (s1 - s0), 0.0) / window_s if b0 >= 0 else 0.0


def wait_quiet(timeout_s: float, spare_cores: float) -> float:
    """Wait (up to timeout_s) for a window in which other processes leave this case's cores idle.
    Returns the seconds waited."""
    t0 = time.perf_counter()
    waited = False
    while timeout_s > 0:
        busy = others_busy_cores()
        if busy <= spare_cores + BUSY_CORES / 2 or time.perf_counter() - t0 >= timeout_s:
            break
        if not waited:
            progress(f"    waiting for other processes to go quiet ({busy:.2f} cores busy) ...")
            waited = True
    return time.perf_counter() - t0


def time_repeats(case: Case, repeats: int, setup: Callable[[], None], body: Callable[[], None]) -> None:
    """Run setup (untimed) then body (timed) `repeats` times, recording the wall time of each body and
    how many cores other processes kept busy meanwhile (from /proc/stat, 10 ms resolution). A repeat
    that other processes took CPU from is re-run, up to 2 x repeats runs in all; before each repeat,
    wait for a quiet moment, up to WAIT_QUIET_S in all for the case."""
    quiet = 0
    r = 0
    wait_left = WAIT_QUIET_S
    while quiet < repeats and r < 2 * repeats:
        r += 1
        if wait_left > 0:
            wait_left -= wait_quiet(wait_left, case.spare_cores)
        setup()
        b0, s0 = _cpu_s()
        t0 = time.perf_counter()
        body()
        dt = time.perf_counter() - t0
        b1, s1 = _cpu_s()
        others = max((b1 - b0) - (s1 - s0), 0.0) / dt if b0 >= 0 else float("nan")
        case.times_s.append(dt)
        case.others_cores.append(others)
        busy = case.disturbed(others)
        quiet += not busy
        flag = "  <- other processes took CPU" if busy else ""
        progress(f"    repeat {r} ({quiet}/{repeats} quiet): {dt:7.3f} s  {case.env_steps / dt:14,.0f} steps/s"
                 f"  (others {others:.2f} cores){flag}")


# --------------------------------------------------------------------------------------------- plant


def staggered(scenario, n: int, margin_s: float) -> list:
    """n copies of scenario, env i starting i/n of the way into it (each keeps >= margin_s of cycle)."""
    from vehicle.scenario import Scenario

    k = len(scenario.time_s)
    room = k - int(np.ceil(margin_s / scenario.dt_s)) - 2
    if room < 1:
        raise ValueError(f"{scenario.name} is too short to stagger with {margin_s} s left per env")
    offs = np.arange(n) * room // n
    return [Scenario(name=f"{scenario.name}@{o * scenario.dt_s:.1f}s", time_s=scenario.time_s[:k - o],
                     target_speed_mps=scenario.target_speed_mps[o:], grade=scenario.grade[o:],
                     initial_speed_mps=float(scenario.target_speed_mps[o]), meta=scenario.meta)
            for o in offs]


def bench_plant(case: Case, repeats: int, warmup_steps: int, stagger: bool = False, with_chain: bool = False) -> None:
    """Plant over WLTC. stagger=False: every env starts the cycle at 0 s (WLTC 3b stands still for the
    first 11.1 s); stagger=True: env i starts i/N of the way into the cycle, so the batch spans all of it.
    with_chain: plant and emulation chain (default driveline, 50 N m regen request held) in one compiled loop,
    vehicle.chain.advance_plant_and_chain, one chain period per 10 physics steps."""
    from vehicle.chain import EmulationChain, advance_plant_and_chain
    from vehicle.cycles import load_cycle
    from vehicle.driveline import load_driveline_preset
    from vehicle.params import load_preset
    from vehicle.plant import Plant

    cycle = load_cycle(CYCLE)
    cycle_steps = int(round(float(cycle.time_s[-1]) / 1e-3))
    if case.steps_per_env > cycle_steps:
        progress(f"    note: {case.steps_per_env} steps run past the end of {CYCLE} ({cycle_steps} steps)")
    scenario = (staggered(cycle, case.n_envs, margin_s=(case.steps_per_env + warmup_steps) * 1e-3 + 1.0)
                if stagger else cycle)
    car = load_preset(PRESET).replace(**OVERRIDES) if OVERRIDES else load_preset(PRESET)
    plant = Plant(car, n_envs=case.n_envs)
    chunk = case.chunk or case.steps_per_env
    n_chunks, rest = divmod(case.steps_per_env, chunk)
    if with_chain:
        chain = EmulationChain(car, load_driveline_preset("default"), n_envs=case.n_envs)
        regen = np.full((case.n_envs, 1), 50.0)
        per_period = int(round(chain.dt_s / 1e-3))

        class _Chained:  # the plant's advance(n_steps) with the chain in the loop
            def __getattr__(self, name):
                return getattr(plant, name)

            def advance(self, n_steps: int) -> None:
                advance_plant_and_chain(plant, chain, regen, max(1, n_steps // per_period))

        runner = _Chained()
    else:
        runner = plant

    def setup() -> None:
        plant.reset(scenario)
        if with_chain:
            chain.reset()

    def body() -> None:
        for _ in range(n_chunks):
            runner.advance(chunk)
        if rest:
            runner.advance(rest)

    t0 = time.perf_counter()
    setup()
    runner.advance(1)  # compiles (or loads from the numba cache)
    first = time.perf_counter() - t0
    done = 1
    t_warm = time.perf_counter()
    while done < warmup_steps or time.perf_counter() - t_warm < WARMUP_MIN_S:  # settle threads, caches, clocks
        runner.advance(chunk)
        done += chunk
        if done > cycle_steps // 2:
            setup()
            done = 1
    progress(f"    warm-up: first call {first:.2f} s (reset + compile/cache load), then {done} steps")
    if not np.all(np.isfinite(plant.state["v"])):
        raise RuntimeError("plant speed is not finite after warm-up")
    time_repeats(case, repeats, setup, body)


# --------------------------------------------------------------------------------------------- CartPole


def bench_cartpole_single(case: Case, repeats: int, seed: int = 0) -> None:
    import gymnasium as gym

    env = gym.make("CartPole-v1")
    actions = np.random.default_rng(seed).integers(0, 2, size=case.steps_per_env)
    resets = [0]

    def setup() -> None:
        env.reset(seed=seed)

    def body() -> None:
        step, reset = env.step, env.reset
        n_reset = 0
        for a in actions:
            _, _, terminated, truncated, _ = step(int(a))
            if terminated or truncated:
                reset()
                n_reset += 1
        resets[0] = n_reset

    setup()
    for a in actions[:1000]:  # warm-up
        _, _, terminated, truncated, _ = env.step(int(a))
        if terminated or truncated:
            env.reset()
    time_repeats(case, repeats, setup, body)
    progress(f"    {resets[0]} resets per repeat")
    env.close()


def bench_cartpole_vec(case: Case, repeats: int, seed: int = 0) -> None:
    import gymnasium as gym

    envs = gym.make_vec("CartPole-v1", num_envs=case.n_envs, vectorization_mode="vector_entry_point")
    actions = np.random.default_rng(seed).integers(0, 2, size=(case.steps_per_env, case.n_envs))

    def setup() -> None:
        envs.reset(seed=seed)

    def body() -> None:
        step = envs.step
        for a in actions:
            step(a)

    setup()
    for a in actions[:50]:  # warm-up
        envs.step(a)
    time_repeats(case, repeats, setup, body)
    envs.close()


# --------------------------------------------------------------------------------------------- machine


def vehicle_source() -> dict[str, object]:
    """Which vehicle package was measured: its path and a SHA-1 over its .py files (the tree may be dirty)."""
    import hashlib

    import vehicle

    root = Path(vehicle.__file__).resolve().parent
    h = hashlib.sha1()
    for f in sorted(root.glob("*.py")):
        h.update(f.name.encode() + b"\0" + f.read_bytes())
    return {"vehicle_path": str(root), "vehicle_src_sha1": h.hexdigest()[:12]}


def machine_info() -> dict[str, object]:
    import gymnasium
    import numba

    cpu = platform.processor() or "unknown"
    cores = None
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
        info = {k.strip(): v.strip() for k, _, v in (ln.partition(":") for ln in out.splitlines())}
        cpu = info.get("Model name", cpu)
        if "Core(s) per socket" in info and "Socket(s)" in info:
            cores = int(info["Core(s) per socket"]) * int(info["Socket(s)"])
    except (OSError, subprocess.CalledProcessError, ValueError):
        pass
    try:
        layer = numba.threading_layer()
    except ValueError:  # no parallel kernel has run yet
        layer = "not initialised"
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True,
                             text=True, check=True).stdout.strip()
        dirty = bool(subprocess.run(["git", "status", "--porcelain", "--", "vehicle"], cwd=REPO,
                                    capture_output=True, text=True, check=True).stdout.strip())
    except (OSError, subprocess.CalledProcessError):
        rev, dirty = "unknown", None
    return {"cpu": cpu, "cores": cores, "nproc": os.cpu_count(), "numba_threads": numba.get_num_threads(),
            "numba_threading_layer": layer, "python": platform.python_version(), "numpy": np.__version__,
            "numba": numba.__version__, "gymnasium": gymnasium.__version__, "git_rev": rev,
            "vehicle_dirty": dirty, "loadavg_1m": round(os.getloadavg()[0], 2),
            "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), **vehicle_source()}


# --------------------------------------------------------------------------------------------- main


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="short run, for smoke tests")
    ap.add_argument("--n-large", type=int, default=4096, help="batch size of the large cases (default 4096)")
    ap.add_argument("--repeats", type=int, default=None, help="timed repeats per case (default 5; quick 2)")
    ap.add_argument("--wait-quiet", type=float, default=None, metavar="S",
                    help="before each repeat wait up to S s for other processes to leave the CPUs idle "
                         "(default 60 s in all per case; quick 0 = don't wait)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a dotted preset parameter for every case, e.g. --set abs.enabled=no (repeatable)")
    args = ap.parse_args(argv)
    for kv in args.set:
        key, sep, value = kv.partition("=")
        if not sep or "." not in key:
            ap.error(f"--set {kv!r}: expected section.field=VALUE")
        try:
            OVERRIDES[key] = float(value)
        except ValueError:
            OVERRIDES[key] = value
    if args.n_large < 1:
        ap.error("--n-large must be >= 1")
    repeats = args.repeats or (2 if args.quick else 5)
    if repeats < 1:
        ap.error("--repeats must be >= 1")
    q = args.quick
    import numba

    threads = numba.get_num_threads()
    global WAIT_QUIET_S
    WAIT_QUIET_S = args.wait_quiet if args.wait_quiet is not None else (0.0 if q else 60.0)
    nl = args.n_large
    n1_steps = 20_000 if q else 200_000
    nl_steps = 200 if q else 2_000
    cp_steps = 20_000 if q else 200_000
    cpv_steps = 100 if q else 2_000
    nl_warm = 200 if q else 1_000

    cases = [
        # the plant's kernel is one numba parallel region: even at N=1 it syncs with every numba thread,
        # so a process busy on the other core slows it down (threads=all, not 1)
        (Case("plant_n1_steps_per_s", "plant WLTC, N=1, chunks of 1000", 1, n1_steps, 1000, threads=threads),
         lambda c: bench_plant(c, repeats, warmup_steps=5_000)),
        (Case("plant_n1_chunk100_steps_per_s", "plant WLTC, N=1, chunks of 100", 1, n1_steps, 100,
              threads=threads),
         lambda c: bench_plant(c, repeats, warmup_steps=5_000)),
        (Case(f"plant_n{nl}_steps_per_s", f"plant WLTC, N={nl}, chunks of 100, staggered", nl,
              nl_steps, 100, threads=threads),
         lambda c: bench_plant(c, repeats, warmup_steps=nl_warm, stagger=True)),
        (Case(f"plant_n{nl}_cyclestart_steps_per_s", f"plant WLTC, N={nl}, chunks of 100, from 0 s", nl,
              nl_steps, 100, threads=threads),
         lambda c: bench_plant(c, repeats, warmup_steps=nl_warm)),
        (Case("chain_n1_steps_per_s", "plant + chain WLTC, N=1, chunks of 1000", 1, n1_steps, 1000,
              threads=threads),
         lambda c: bench_plant(c, repeats, warmup_steps=5_000, with_chain=True)),
        (Case(f"chain_n{nl}_steps_per_s", f"plant + chain WLTC, N={nl}, chunks of 100, staggered", nl,
              nl_steps, 100, threads=threads),
         lambda c: bench_plant(c, repeats, warmup_steps=nl_warm, stagger=True, with_chain=True)),
        (Case("cartpole_single_steps_per_s", "CartPole-v1 gym.make, N=1", 1, cp_steps, None),
         lambda c: bench_cartpole_single(c, repeats)),
        (Case(f"cartpole_vec{nl}_steps_per_s", f"CartPole-v1 make_vec vector_entry_point, N={nl}", nl,
              cpv_steps, None),
         lambda c: bench_cartpole_vec(c, repeats)),
    ]
    def target_for(case: Case) -> float | None:
        if not case.key.startswith("plant_"):
            return None
        return TARGETS["plant_n1_steps_per_s" if case.n_envs == 1 else "plant_nlarge_steps_per_s"]

    load0 = round(os.getloadavg()[0], 2)
    t_start = time.perf_counter()
    for i, (case, run) in enumerate(cases, 1):
        chunk = f", chunk {case.chunk}" if case.chunk else ""
        progress(f"[{i}/{len(cases)}] {case.label}: {case.steps_per_env:,} steps/env x {case.n_envs} env"
                 f"{chunk}, {repeats} repeats")
        run(case)
    elapsed = time.perf_counter() - t_start
    info = machine_info()

    # ---- table
    print()
    print(f"Plant throughput ({CYCLE}, preset {PRESET}, 1 ms physics step); steps/s = env-steps per second, "
          f"best run of {repeats}+ repeats (median of the quiet runs alongside)")
    print(f"cpu: {info['cpu']}  nproc {info['nproc']}  numba threads {info['numba_threads']} "
          f"({info['numba_threading_layer']})  python {info['python']}  numpy {info['numpy']}  "
          f"numba {info['numba']}  gymnasium {info['gymnasium']}")
    print(f"code: repo {info['git_rev']} (vehicle/ modified: {info['vehicle_dirty']}); measured vehicle "
          f"package {info['vehicle_path']} sha1 {info['vehicle_src_sha1']};  {info['date_utc']}")
    head = (f"{'case':<52} {'env-steps':>10} {'best steps/s':>13} {'median':>11} {'others':>7} "
            f"{'target':>12}  {''}")
    print(head)
    print("-" * len(head))
    for case, _ in cases:
        tgt = target_for(case)
        verdict = "" if tgt is None else ("pass" if case.best >= tgt else "MISS")
        tgt_s = "" if tgt is None else f">= {tgt:,.0f}"
        print(f"{case.label:<52} {case.env_steps:>10,} {case.best:>13,.0f} {case.median:>11,.0f} "
              f"{case.others_cores[case.i_best]:>7.2f} {tgt_s:>12}  {verdict}")
    print("others: cores kept busy by other processes during the best repeat (0 = quiet machine; the "
          "single-threaded CartPole leaves one core spare)")
    by_key = {case.key: case for case, _ in cases}
    plant_nl, cp_vec = by_key[f"plant_n{nl}_steps_per_s"], by_key[f"cartpole_vec{nl}_steps_per_s"]
    plant_1, cp_1 = by_key["plant_n1_steps_per_s"], by_key["cartpole_single_steps_per_s"]
    print(f"plant / CartPole: N=1 {plant_1.best / cp_1.best:.2f}x, N={nl} {plant_nl.best / cp_vec.best:.2f}x"
          f"   (total {elapsed:.0f} s)")

    # ---- JSON (last line)
    result: dict[str, object] = {
        "plant_n1_steps_per_s": round(plant_1.best),
        "plant_n4096_steps_per_s": round(plant_nl.best) if nl == 4096 else None,
        "cartpole_single_steps_per_s": round(cp_1.best),
        "cartpole_vec4096_steps_per_s": round(cp_vec.best) if nl == 4096 else None,
        "chain_n1_steps_per_s": round(by_key["chain_n1_steps_per_s"].best),
        "chain_n4096_steps_per_s": round(by_key[f"chain_n{nl}_steps_per_s"].best) if nl == 4096 else None,
        # what the chain adds to the plant's cost (target <= 30 %)
        "chain_added_cost_n1_percent": round(100.0 * (plant_1.best / by_key["chain_n1_steps_per_s"].best - 1), 1),
        "chain_added_cost_nlarge_percent": round(
            100.0 * (plant_nl.best / by_key[f"chain_n{nl}_steps_per_s"].best - 1), 1),
    }
    for case, _ in cases:
        result.setdefault(case.key, round(case.best))
        result[case.key.replace("_steps_per_s", "_median_steps_per_s")] = round(case.median)
        result[case.key.replace("_steps_per_s", "_others_cores")] = round(case.others_cores[case.i_best], 3)
    result.update({
        "n_large": nl, "statistic": "best repeat", "repeats": repeats, "wait_quiet_s": WAIT_QUIET_S,
        "runs": {case.key: len(case.times_s) for case, _ in cases}, "quick": q,
        "cycle": CYCLE, "preset": PRESET,
        "steps_per_env": {case.key: case.steps_per_env for case, _ in cases},
        "target_plant_n1_steps_per_s": TARGETS["plant_n1_steps_per_s"],
        "target_plant_nlarge_steps_per_s": TARGETS["plant_nlarge_steps_per_s"],
        "pass_plant_n1": plant_1.best >= TARGETS["plant_n1_steps_per_s"],
        "pass_plant_nlarge": plant_nl.best >= TARGETS["plant_nlarge_steps_per_s"],
        "elapsed_s": round(elapsed, 1), "loadavg_1m_before": load0,
        **info,
    })
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
