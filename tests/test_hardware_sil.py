"""The runner against the simulated car over CAN: parity with the env, every listed fault, replay determinism,
crash-surviving logs, the signal table, real time and the CLI."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import can
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings

from hardware.faults import FAULTS, run_fault
from hardware.gate import GateConfig, GateState
from hardware.replay import read_periods, replay_log
from hardware.runner import RunnerConfig
from hardware.sil import PARITY_KEYS, run_sil
from regen.cli import main
from regen_env.core import car_setup
from vehicle import cycles
from vehicle.chain import ChainParams

ROOT = Path(__file__).resolve().parents[1]
STOP = cycles.stop(v0_mps=25.0, decel_mps2=4.0)


@pytest.fixture(scope="module")
def sil_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("sil")
    return run_sil("proportional-0.4", cycle=STOP, out_dir=out), out


def test_sil_matches_the_env_within_two_percent(sil_run):
    res, _ = sil_run
    assert res.final_state == "active" and res.unsafe_commands == 0, [e for e in res.events if e[1] == "fault"]
    assert res.sil["regen_energy_kwh"] > 0.01  # the EHB really emulated regen over CAN
    assert res.sil["valid"] is True and res.env["valid"] is True  # a flag, as regen evaluate --json has it
    for k in PARITY_KEYS:
        assert res.difference_percent[k] is not None and abs(res.difference_percent[k]) <= 2.0, (k, res.sil[k],
                                                                                                 res.env[k])
    assert res.parity_ok()


def test_a_shortened_sil_is_compared_with_the_same_stretch_of_the_env():
    """--duration D: the env side of the parity covers the same D seconds as the SIL (it covered the whole
    drive, so the parity read NO for every shortened run: 4.171 kWh against 8e-05 kWh)."""
    res = run_sil("proportional-0.4", cycle=STOP, duration_s=6.0)
    assert res.env["distance_km"] == pytest.approx(res.sil["distance_km"], rel=1e-3)
    assert res.parity_ok(), res.difference_percent


def test_sil_without_the_gate_active_recovers_nothing():
    """Negative control: never armed, the same drive and policy recover no energy over CAN (the parity above
    is not a comparison of the env with itself)."""
    res = run_sil("proportional-0.4", cycle=STOP, with_env=False, duration_s=6.0, arm_at_cycle=10**9)
    assert res.final_state == "disarmed" and res.sil["regen_energy_kwh"] == 0.0


def test_replay_of_the_log_gives_identical_commands(sil_run):
    res, _ = sil_run
    rep = replay_log(res.files["frames"], "proportional-0.4")
    assert rep["commands_compared"] > 1000 and rep["identical"] == rep["commands_compared"], rep["first_difference"]
    assert rep["final_state"] == "active"


def test_replay_detects_a_changed_policy(sil_run):
    res, _ = sil_run
    rep = replay_log(res.files["frames"], "proportional-0.2")
    assert rep["identical"] < rep["commands_compared"]


def test_signal_table_is_read_by_regen_replay(sil_run, capsys):
    res, _ = sil_run
    from vehicle.logs import read_log

    log = read_log(res.files["signals"])
    assert log.n_samples > 1000 and "speed_mps" in log and "meas_wheel_speed_fl_rad_s" in log
    assert float(np.max(log["ehb_request_fl_pa"])) > 5e5 and float(np.max(log["gate_state"])) == 2.0
    # the table starts at the first cycle with every input received: no row of zeros before the car spoke
    assert log["speed_mps"][0] == pytest.approx(STOP.initial_speed_mps, abs=0.5)
    assert float(np.min(log["meas_wheel_speed_fl_rad_s"][:10])) > 50.0
    rc = main(["replay", "--log", res.files["signals"], "--preset", "saab-93-ehb", "--json"])
    row = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rc == 0 and row["distance_km"] == pytest.approx(log.distance_m() / 1000, rel=0.02)
    assert row["speed_rms_error_mps"] < 0.6


def test_events_log_says_why(sil_run):
    res, _ = sil_run
    text = Path(res.files["events"]).read_text()
    assert " armed -: operator arm with all interlocks" in text and " active -: EHB follows" in text


@pytest.mark.parametrize("name", sorted(FAULTS))
def test_fault_reaches_the_safe_state_with_zero_unsafe_commands(name):
    r = run_fault(name)
    assert r["active_at_injection"] and r["ehb_pressure_at_injection_bar"] > 5.0  # braking when it struck
    assert r["unsafe_commands"] == 0, r["unsafe_detail"]
    assert r["reaction_periods"] is not None and r["reaction_periods"] <= 1, r
    want = {"disarmed": "disarmed", "ehb_timeout": "ehb_timeout"}.get(r["expected"], "fault")
    assert r["safe_state"] == want
    assert r["logged_reason"], r
    if want == "fault":
        assert r["detected_cycle"] <= r["condition_cycle"]
    if name == "bus_off":
        assert r["recovered_active"]  # after recovery, reset and re-arm it runs again


def test_fault_list_covers_the_issue():
    issue = {"dropped_frames", "stale_inputs", "counter_skip", "counter_repeat", "bad_checksum", "wrong_dlc",
             "foreign_sender", "bus_off", "policy_raises", "policy_nan", "policy_overrun", "estop",
             "interlock_k15", "interlock_usam", "ehb_fault", "pressure_mismatch", "wheel_speed_mismatch",
             "clock_jump", "logger_killed", "runner_killed", "disarm_during_braking", "pressure_above_max",
             "pressure_rate", "request_while_disarmed"}
    assert issue <= set(FAULTS)


def test_cli_inject_json_and_list(capsys):
    assert main(["sil", "--inject", "estop", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert {"fault", "safe_state", "reaction_periods", "unsafe_commands", "logged_reason"} <= set(r)
    assert r["fault"] == "estop" and r["unsafe_commands"] == 0 and "e-stop" in r["logged_reason"]
    assert main(["sil", "--list-faults", "--json"]) == 0
    assert {f["fault"] for f in json.loads(capsys.readouterr().out)} == set(FAULTS)
    assert main(["sil", "--inject", "no_such_fault"]) == 2
    assert "unknown fault" in capsys.readouterr().err


def test_cli_sil_json(tmp_path, capsys):
    rc = main(["sil", "--cycle", "stop:v0_mps=15,decel_mps2=3", "--policy", "coast", "--json", "--out",
               str(tmp_path)])
    r = json.loads(capsys.readouterr().out)
    assert rc == 0 and set(r["sil"]) == set(r["env"]) and set(r["difference_percent"]) <= set(r["sil"])
    assert r["final_state"] == "active" and r["unsafe_commands"] == 0


def test_realtime_sil_arms_and_brakes_over_udp_multicast(tmp_path):
    from hardware.runner import RunnerConfig

    # a shared test machine can stall either thread for tens of ms: wide stale and clock limits, so that this
    # test checks the real-time path end to end (the limits themselves are tested in lock step)
    cfg = RunnerConfig(stale_cycles=30, max_clock_gap_periods=30.0)
    res = run_sil("proportional-0.4", cycle=STOP, realtime=True, with_env=False, duration_s=4.0,
                  interface="udp_multicast", config=cfg, out_dir=tmp_path)
    assert res.unsafe_commands == 0 and res.final_state == "active", res.events
    assert res.stats["cycles"] > 300 and res.sil["regen_energy_kwh"] > 0.0
    # the runner's own frames looped back by the multicast bus are not logged as received: the log replays
    rep = replay_log(res.files["frames"], "proportional-0.4", config=cfg)
    assert rep["commands_compared"] > 300 and rep["identical"] == rep["commands_compared"], rep["first_difference"]


_KILL_CHILD = textwrap.dedent("""
    import os, sys
    from hardware.runner import Runner
    from hardware.sil import run_sil
    from vehicle import cycles

    class Marking(Runner):
        def cycle(self, now):
            out = super().cycle(now)
            os.write(1, f"{now:.6f}\\n".encode())  # reaches the parent even after kill -9 (pipe buffer)
            return out

    run_sil("proportional-0.4", cycle=cycles.stop(v0_mps=25.0, decel_mps2=1.0), realtime=True, with_env=False,
            out_dir=sys.argv[1], runner_factory=Marking)
""")


def test_frame_log_survives_kill_9_losing_at_most_100_ms(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-c", _KILL_CHILD, str(tmp_path)], stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, env=env, cwd=ROOT)
    log = tmp_path / "sil.log"
    t_end = time.monotonic() + 240
    while time.monotonic() < t_end and (not log.exists() or log.stat().st_size < 200_000):
        time.sleep(0.2)
    os.kill(proc.pid, signal.SIGKILL)
    out, _ = proc.communicate(timeout=30)
    marks = [float(x) for x in out.decode().split()]
    assert log.exists() and len(marks) > 100
    periods = read_periods(log)
    last_logged = periods[-1][0]
    loss_s = marks[-1] - last_logged
    assert 0.0 <= loss_s <= 0.1, loss_s
    # and everything before is intact: the logged periods are the marked ones, in order
    assert [round(t, 6) for t, _, _ in periods] == [round(m, 6) for m in marks[:len(periods)]]


def test_deploy_dry_run_sends_nothing(tmp_path, capsys):
    ch = f"deploy-test-{os.getpid()}"
    mon = can.Bus(interface="virtual", channel=ch)
    try:
        rc = main(["deploy", "--policy", "proportional-0.4", "--interface", "virtual", "--channel", ch,
                   "--dry-run", "--duration", "0.3", "--no-realtime", "--json", "--out", str(tmp_path)])
        stats = json.loads(capsys.readouterr().out)
        # exit 1 only for a drive that ended in FAULT: here at most a stall of this shared VM (a clock jump)
        assert (rc == 0 or stats["fault"] == "clock_jump") and stats["dry_run"] and stats["cycles"] >= 10
        assert mon.recv(0.0) is None  # not one frame on the bus
        # no car on this bus: what no frame carried is an empty cell in the signal table, not a car at rest
        import csv

        rows = list(csv.DictReader(open(stats["files"]["signals"])))
        assert len(rows) >= 10 and all(r["speed_mps"] == "" for r in rows)
        assert all(r["meas_wheel_speed_fl_rad_s"] == "" for r in rows) and rows[0]["gate_state"] != ""
        assert Path(stats["files"]["signals"]).read_text().count("\n") >= 10
    finally:
        mon.shutdown()


def test_the_frame_log_names_the_channel_the_runner_sent_on(tmp_path, capsys):
    """The runner's own frames (heartbeat, requests) carry no channel; the candump log books them on --channel."""
    ch = f"deploy-channel-{os.getpid()}"
    rc = main(["deploy", "--policy", "proportional-0.4", "--interface", "virtual", "--channel", ch,
               "--duration", "0.2", "--no-realtime", "--json", "--out", str(tmp_path)])
    stats = json.loads(capsys.readouterr().out)
    sent = [m for m in can.CanutilsLogReader(stats["files"]["frames"]) if not m.is_rx]
    assert rc in (0, 1) and len(sent) >= 10 and {m.channel for m in sent} == {ch}


def test_deploy_with_a_bad_interface_is_one_line_exit_2(capsys):
    assert main(["deploy", "--policy", "proportional-0.4", "--interface", "no-such-interface", "--dry-run",
                 "--duration", "0.1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no-such-interface" in err[0]


@pytest.mark.skipif(not Path("/sys/class/net/vcan0").exists(),
                    reason="no vcan0 on this kernel (modprobe vcan; ip link add dev vcan0 type vcan; "
                           "ip link set up vcan0): the socketcan paths run where it exists")
def test_deploy_dry_run_on_socketcan_vcan0(tmp_path, capsys):
    rc = main(["deploy", "--policy", "proportional-0.4", "--interface", "socketcan", "--channel", "vcan0",
               "--dry-run", "--duration", "0.3", "--json", "--out", str(tmp_path)])
    assert rc == 0 and json.loads(capsys.readouterr().out)["cycles"] >= 10


def test_runner_refuses_a_bev():
    from hardware.replay import ReplayBus
    from hardware.runner import Runner

    with pytest.raises(ValueError, match="own motor"):
        Runner(ReplayBus(), "no-regen", "bev-compact")


def test_runner_accepts_a_callable_policy():
    from hardware.replay import ReplayBus
    from hardware.runner import Runner

    r = Runner(ReplayBus(), lambda obs: np.full((1, 1), 0.5))
    out = r.cycle(1.0)
    assert out.state == GateState.DISARMED and r.last_action[0, 0] == 0.5 and r.regen_nm.sum() == 0.0


def test_frames_queued_before_the_loop_starts_are_dropped_not_judged():
    """A receive buffer that filled while nobody read it (the runner's bus opened seconds before its loop)
    holds old frames and then a gap; judged, the gap reads as a counter skip. The loop starts on a clean bus,
    and the counter check still catches a skip among frames that arrive while it runs."""
    from hardware.dbc import codec
    from hardware.gate import GateConfig
    from hardware.runner import Runner, RunnerConfig
    from hardware.sil import make_bus

    c, ch = codec(), f"backlog-{os.getpid()}"
    car, runner_bus = make_bus("virtual", ch), make_bus("virtual", ch)
    sp = c.spec("WHEEL_SPEEDS_FRONT")

    def frame(counter: int) -> can.Message:
        return can.Message(arbitration_id=sp.frame_id, data=c.encode(sp.name, [0.0] * len(sp.signals), counter),
                           is_extended_id=False)

    try:
        slow = 0.1  # a long period: a loaded test machine must not read as a clock jump
        r = Runner(runner_bus, "no-regen", config=RunnerConfig(period_s=slow, gate=GateConfig(period_s=slow)))
        for k in (*range(20), 9):  # 0..15, 0..3, then a gap to 9
            car.send(frame(k))
        live = iter((0, 1, 5))  # while the loop runs (one frame a period), 5 after 1 is a skip

        def feed() -> bool:
            k = next(live, None)
            if k is not None:
                car.send(frame(k))
            return k is None

        stats = r.run(should_stop=feed)
        assert stats["backlog_discarded"] == 21 and stats["cycles"] == 3
        assert r.gate.state == GateState.FAULT and r.gate.fault_name == "counter"
        assert r.gate.fault_reason == "WHEEL_SPEEDS_FRONT: counter 5 after 1 (skipped)", r.events
    finally:
        car.shutdown()
        runner_bus.shutdown()


def test_a_saved_sb3_model_runs_on_the_runner_with_parity(tmp_path):
    """A stable-baselines3 model .zip (untrained, deterministic) deploys through the runner unchanged."""
    pytest.importorskip("stable_baselines3")
    import gymnasium as gym
    from stable_baselines3 import PPO

    import regen_env  # noqa: F401  (registers the envs)
    from regen_env.sb3 import SB3VecEnv

    vec = gym.make_vec("RegenBraking-v0", num_envs=1, vectorization_mode="vector_entry_point", control_period_s=0.01)
    model = PPO("MlpPolicy", SB3VecEnv(vec), device="cpu", seed=0, policy_kwargs={"net_arch": [8]})
    import torch

    with torch.no_grad():  # untrained, but asking for regen: the mean action sits at 0.6 of the action box
        model.policy.action_net.bias.fill_(0.2)
    model.save(tmp_path / "model.zip")
    vec.close()
    # the chain's parity on a 4 s stop: without the engagement ramp, which by design withholds half of the
    # first 50 ms of regen (1 % of this stop's; tests below) and has no counterpart in the env
    res = run_sil(str(tmp_path / "model.zip"), cycle=cycles.stop(v0_mps=12.0, decel_mps2=3.0, hold_s=0.3),
                  config=RunnerConfig(engage_ramp_s=0.0),  # the policy's time is not checked here (untimed)
                  setup_hook=lambda h: setattr(h.runner, "policy_clock", lambda: 0.0))
    assert res.policy.startswith("sb3:") and res.final_state == "active" and res.unsafe_commands == 0
    assert abs(res.difference_percent["regen_energy_kwh"]) <= 2.0 and res.sil["regen_energy_kwh"] > 0.0
    assert torch.get_num_threads() == 1  # the runner's one core: no intra-op worker to wait on


def _frames_strategy():
    from hypothesis import strategies as st

    from hardware.dbc import codec

    cdc = codec()
    names = sorted(cdc.by_name)

    def build(args):
        name, counter, fracs, corrupt = args
        sp = cdc.spec(name)
        vals = [lo + f * (hi - lo) for f, lo, hi in zip(fracs, sp.phys_min, sp.phys_max, strict=False)]
        vals += [0.0] * (len(sp.signals) - len(vals))
        data = bytes(cdc.encode(name, vals, counter))
        if corrupt == 1:
            data = data[:5]
        elif corrupt == 2:
            data = bytes([data[0] ^ 0x10]) + data[1:]
        return can.Message(arbitration_id=sp.frame_id, data=data, is_extended_id=False)

    frame = st.tuples(st.sampled_from(names), st.integers(0, 15), st.lists(st.floats(0, 1), max_size=6),
                      st.sampled_from([0, 0, 0, 1, 2])).map(build)
    return st.lists(st.lists(frame, max_size=14), min_size=1, max_size=20)


@pytest.fixture(scope="module")
def fuzz_runner_factory():
    from hardware.replay import ReplayBus
    from hardware.runner import Runner

    def make():
        bus = ReplayBus()
        return bus, Runner(bus, "proportional-0.4")

    make()  # compile once
    return make



@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(periods=_frames_strategy())
def test_fuzz_the_runner_random_frames_random_orders_no_crash_no_unsafe_frame(fuzz_runner_factory, periods):
    from hardware.dbc import CMD, codec
    from hardware.gate import GateConfig

    cdc, limit = codec(), GateConfig()
    bus, runner = fuzz_runner_factory()
    prev = np.zeros(4)
    for k, frames in enumerate(periods):
        bus.rx.extend(frames)
        runner.cycle(100.0 + 0.01 * k)
        for m in [m for m in bus.sent if m.arbitration_id == cdc.spec(CMD).frame_id]:
            d = cdc.decode_dict(m.arbitration_id, m.data)
            p = np.array([d[f"ehb_request_{c}_pa"] for c in ("fl", "fr", "rl", "rr")])
            assert np.all(p <= limit.max_pressure_pa + 1) and (p - prev).max() <= 20e5 + 5001
            assert d["ehb_enable"] > 0.5 or not np.any(p > 0)
            if np.any(p > 0):
                assert runner.gate.state == GateState.ACTIVE
            prev = p
        bus.sent.clear()


def test_engaging_at_speed_ramps_the_request_in_within_the_gates_rise_limit():
    """Engaged while coasting at 25 m/s with the chain's regen rise limit off, full regen at once steps the EHB
    request by 36 bar in one period: the gate blocks it (pressure_rate, no unsafe frame). The runner's
    engagement ramp, by default as long as the gate's maximum pressure takes at its rise limit (0.05 s), brings
    the same request in without a fault; so does the chain's own rise limit (default on) without the ramp."""
    assert RunnerConfig().engage_ramp_s == pytest.approx(GateConfig().max_pressure_pa / GateConfig().max_rate_pa_per_s)
    drive = cycles.stop(v0_mps=25.0, decel_mps2=4.0)
    free = car_setup("saab-93-ehb", chain=ChainParams(hybrid_share=1.0, regen_rise_limit_nm_per_s=0.0))
    step = run_sil("constant-1.0", free, cycle=drive, config=RunnerConfig(engage_ramp_s=0.0), with_env=False)
    assert step.final_state == "fault" and step.unsafe_commands == 0
    assert [e[2] for e in step.events if e[1] == "fault"] == ["pressure_rate"]
    ramped = run_sil("constant-1.0", free, cycle=drive, with_env=False)
    assert ramped.final_state == "active" and ramped.unsafe_commands == 0
    assert ramped.sil["regen_energy_kwh"] > 0.0
    limited = run_sil("constant-1.0", cycle=drive, config=RunnerConfig(engage_ramp_s=0.0), with_env=False)
    assert limited.final_state == "active" and limited.unsafe_commands == 0
    assert limited.sil["regen_energy_kwh"] > 0.0
    with pytest.raises(ValueError, match=r"RunnerConfig.engage_ramp_s = -1: expected seconds in \[0, 10\]"):
        RunnerConfig(engage_ramp_s=-1)


def test_a_policy_slow_on_its_first_call_does_not_fault_the_first_period():
    """A torch model's first call takes milliseconds of lazy set-up: the runner makes it before its loop, so
    the first period does not read it as an overrun (the zoo model faulted at cycle 0 on WLTC before)."""
    calls = []

    def slow_first(obs):
        calls.append(len(calls))
        if len(calls) == 1:  # 20 ms of work, four times the policy's 5 ms budget (the SIL clocks CPU time)
            end = time.thread_time() + 0.02
            while time.thread_time() < end:
                pass
        return np.zeros((obs.shape[0], 1))

    res = run_sil(slow_first, cycle=cycles.stop(v0_mps=12.0, decel_mps2=3.0, hold_s=0.3), with_env=False)
    assert res.final_state == "active" and res.unsafe_commands == 0
    assert not [e for e in res.events if e[1] == "fault"]


def test_deploy_keeps_a_drives_logs_and_says_when_a_drive_ended_in_fault(tmp_path, capsys, monkeypatch):
    ch = f"deploy-keep-{os.getpid()}"
    args = ["deploy", "--policy", "proportional-0.4", "--interface", "virtual", "--channel", ch, "--dry-run",
            "--duration", "0.2", "--no-realtime", "--json"]
    ran = (0, 1)  # 1: ended in FAULT, which a stall of this shared VM can cause (a clock jump); tested below
    assert main(args + ["--out", str(tmp_path)]) in ran
    first = (tmp_path / "deploy.log").read_bytes()
    capsys.readouterr()
    assert main(args + ["--out", str(tmp_path)]) == 2  # refused before the bus is opened
    assert "already holds a drive's logs (deploy.log, deploy_signals.csv, deploy_events.txt)" in capsys.readouterr().err
    assert (tmp_path / "deploy.log").read_bytes() == first
    assert main(args + ["--out", str(tmp_path), "--overwrite"]) in ran
    monkeypatch.chdir(tmp_path)  # without --out: a new time-stamped folder per drive
    assert main(args) in ran and main(args) in ran  # two drives, two folders (a suffix within one second)
    made = sorted((tmp_path / "out" / "deploy").iterdir())
    assert len(made) == 2 and all(re.fullmatch(r"\d{8}-\d{6}(-2)?", m.name) for m in made)
    assert all((m / "deploy_signals.csv").is_file() for m in made)
    capsys.readouterr()

    from hardware.gate import GateState
    from hardware.runner import Runner

    real_run = Runner.run

    def ends_in_fault(self, *a, **k):  # the drive's last period latched the gate in FAULT
        stats = real_run(self, *a, **k)
        self.gate.state, self.gate.fault_name, self.gate.fault_reason = GateState.FAULT, "estop", "operator e-stop"
        return stats

    monkeypatch.setattr(Runner, "run", ends_in_fault)
    assert main(args + ["--out", str(tmp_path / "f")]) == 1
    assert "ended in FAULT estop: operator e-stop" in capsys.readouterr().err


def test_sil_checks_every_policy_name_and_the_inject_flags_before_any_run(capsys, monkeypatch):
    import hardware.faults
    import hardware.sil

    runs = []
    monkeypatch.setattr(hardware.sil, "run_sil", lambda *a, **k: runs.append(a))
    monkeypatch.setattr(hardware.faults, "run_fault", lambda *a, **k: runs.append(a))
    assert main(["sil", "--policy", "proportional-0.4,bogus", "--json"]) == 2
    out = capsys.readouterr()
    assert out.out == "" and "--policy 'bogus': unknown strategy 'bogus'" in out.err
    assert main(["sil", "--inject", "estop", "--cycle", "udds", "--realtime", "--seed", "3"]) == 2
    assert "--cycle, --realtime, --seed would be ignored: leave them out" in capsys.readouterr().err
    assert main(["sil", "--inject", "estop", "--policy", "proportional-0.4,coast", "--cycle", "udds"]) == 2
    assert "one strategy, not 2; --cycle would be ignored" in capsys.readouterr().err
    assert runs == []  # every refusal came before the first run


def test_a_dry_run_logs_the_pressures_it_would_command_and_sends_none(tmp_path):
    from hardware.runner import Runner
    from vehicle.logs import read_log

    class Dry(Runner):
        def __init__(self, *a, **k):
            super().__init__(*a, **k, dry_run=True)

    res = run_sil("proportional-0.4", cycle=STOP, with_env=False, out_dir=tmp_path, runner_factory=Dry)
    log = read_log(res.files["signals"])
    assert float(np.max(log["ehb_request_fl_pa"])) > 5e5  # what proportional-0.4 would ask of the EHB
    assert float(np.max(log["gate_state"])) < 2.0  # armed by the simulated operator, never active: nothing sent
    assert float(np.max(np.abs(log["meas_ehb_pressure_fl_pa"]))) < 1e4  # and the car's EHB never built it up
    assert res.unsafe_commands == 0 and res.final_state != "active"
