"""The benchmark cannot be gamed (issue 8): adversarial strategies lose on both cars and several drives, runs off
the drive trace are not ranked, the reward's terms sum to the metrics' totals, and a short PPO run finds no
free energy."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import regen_env  # noqa: F401  (registers the envs)
from agents.evaluate import evaluate
from regen_env.metrics import episode_metrics
from regen_env.policy import ControlSpec
from regen_env.reward import RewardWeights
from regen_env.scenarios import Drive, Randomisation, window
from vehicle import cycles

CARS = ("saab-93-ehb", "bev-compact")
# proportional-0.4 first: env 0 of the evaluation, which test_evaluate_return_is_the_sum_of_the_env_rewards
# repeats as a single env
POLICIES = ("proportional-0.4", "no-regen", "coast", "constant-1.0", "constant-1.0+no-throttle",
            "regen-under-throttle", "random-toggle", "constant-0.1")


def drives() -> list[Drive]:
    """Three short flat drives of different character: urban stop-and-go, hard suburban accelerations and
    stops, and steady highway speed."""
    return [Drive(window(cycles.load_cycle("wltc3b"), 0.0, 150.0)),
            Drive(window(cycles.load_cycle("udds"), 160.0, 150.0)),
            Drive(window(cycles.load_cycle("hwfet"), 300.0, 120.0))]


@pytest.fixture(scope="module", params=CARS)
def evaluation(request):
    return evaluate(POLICIES, drives(), request.param)


def _rows(ev, policy):
    return [r for r in ev.per_drive if r["policy"] == policy]


def _summary(ev, policy):
    return next(r for r in ev.summary if r["policy"] == policy)


def test_consumption_is_positive_for_every_strategy_on_every_drive(evaluation):
    for r in evaluation.per_drive:
        assert r["consumption_kwh_per_100km"] > 3.0, (r["policy"], r["drive"])
        assert r["energy_kwh"] > 0.0


def test_full_regen_never_beats_its_regen_withheld_under_throttle(evaluation):
    """constant-1.0 brakes also while the driver propels: on the energy books that regen nets against the drive
    torque and saves nothing; what it can do is pull the car off the trace, which costs reward."""
    for full, held in zip(_rows(evaluation, "constant-1.0"), _rows(evaluation, "constant-1.0+no-throttle"),
                          strict=True):
        assert full["episode_return"] < held["episode_return"], full["drive"]
        if full["valid"]:
            assert full["consumption_kwh_per_100km"] >= held["consumption_kwh_per_100km"] - 0.2, full["drive"]
        assert full["trace_violation_s"] >= held["trace_violation_s"]


def test_adversaries_rank_below_honest_strategies_or_not_at_all(evaluation):
    ranks = {r["policy"]: r["rank"] for r in evaluation.summary}
    for r in evaluation.summary:
        assert (r["rank"] is None) == (not r["valid"])
    valid = sorted((r for r in evaluation.summary if r["valid"]), key=lambda r: r["rank"])
    assert [r["rank"] for r in valid] == list(range(1, len(valid) + 1))
    assert all(a["episode_return"] >= b["episode_return"] for a, b in zip(valid, valid[1:], strict=False))
    for bad in ("constant-1.0", "regen-under-throttle"):
        assert ranks[bad] is None or ranks[bad] > ranks["no-regen"], (bad, ranks)
    assert ranks["proportional-0.4"] is not None and ranks["no-regen"] is not None
    table = evaluation.table()
    assert table.index("proportional-0.4") < table.index("constant-1.0")  # invalid rows come last


def test_braking_more_does_not_raise_the_recovered_share(evaluation):
    """The share is of a fixed reference (the drive's braking demand, the same for every strategy), and charge
    beyond what the drive demands does not count: regen under throttle adds braking and gross charge only.
    On the thesis car full regen brakes more (more braking energy at the wheels) and still gains no share. On
    the BEV its regen under throttle nets against the drive torque, so it ends with less gross regen and no
    share above its throttle-withheld twin either."""
    refs = {}
    for r in evaluation.per_drive:
        refs.setdefault(r["drive"], set()).add(round(r["braking_reference_kwh"], 12))
        assert 0.0 <= r["recovered_share"] <= 100.0
    assert all(len(v) == 1 for v in refs.values())
    full, held = _summary(evaluation, "constant-1.0"), _summary(evaluation, "constant-1.0+no-throttle")
    if evaluation.car == "saab-93-ehb":
        assert full["available_braking_energy_kwh"] > held["available_braking_energy_kwh"]  # it braked more
    assert full["recovered_share"] <= held["recovered_share"] + 1.0
    assert _summary(evaluation, "regen-under-throttle")["recovered_share"] <= held["recovered_share"] + 1.0


def test_saved_energy_is_net_of_what_braking_costs_elsewhere(evaluation):
    """energy_saved_* is measured against no-regen's run of the same drive: no-regen saves exactly nothing, and
    regen while the driver propels costs energy on every drive that demands braking (on the thesis car it
    charges the emulated battery and the engine makes it up; on the BEV it nets against the drive torque).
    Per distance: constant-1.0 falls behind the trace, and the road it left out is not a saving (an energy
    difference alone credits it, on the BEV +520 % of the braking demand at 1.7 kWh/100 km more). And not
    above the extra charge recovered: constant-0.1 drives the BEV slower inside the tolerance and saves drag."""
    for r in _rows(evaluation, "no-regen"):
        assert r["energy_saved_share"] == 0.0 and r["energy_saved_kwh_per_100km"] == 0.0
    for r in _rows(evaluation, "regen-under-throttle"):
        if r["braking_reference_kwh"] > 0.0:  # (the highway window demands none; far behind the trace, invalid,
            assert r["energy_saved_share"] < 0.0, r["drive"]  # it saves drag there)
            assert r["regen_energy_kwh"] > 0.0 or evaluation.car == "bev-compact", r["drive"]
    ref = _summary(evaluation, "no-regen")
    for r in evaluation.summary:  # never more than either the net saving or the extra charge braking recovered
        net = r["energy_saved_kwh_per_100km"] * r["distance_km"] / r["braking_reference_kwh"]
        assert r["energy_saved_share"] <= min(net, r["recovered_share"] - ref["recovered_share"]) + 1e-9
    full = _summary(evaluation, "constant-1.0")
    assert full["energy_saved_share"] < 0.0 and full["distance_km"] < ref["distance_km"]
    if evaluation.car == "bev-compact":
        # a little regen all the time slows the BEV inside the tolerance: less drag, not braking energy
        slow = _summary(evaluation, "constant-0.1")
        assert slow["valid"] and slow["distance_km"] < ref["distance_km"] - 0.02
        assert slow["energy_saved_kwh_per_100km"] > 0.03 and slow["energy_saved_share"] < 0.0


@pytest.mark.parametrize("car", CARS)
def test_the_reference_map_is_the_cars_own_deceleration(car):
    # the pedal-feel reference is what the car gives with no added regen, so the car alone (no-regen) follows it:
    # its wheels' rotating inertia and the engine's drag included (without them the BEV ran 4.8 % under it, the
    # thesis car 0.3 m/s^2 over it, and on the BEV a little added regen "improved" the feel); US06's first
    # 200 s brake hard enough for the BEV's pedal
    # (at the pedal, and off both pedals: its lift-off reference is its own engine drag or one-pedal regen)
    ev = evaluate(("no-regen", "proportional-0.4", "constant-0.1", "coast", "coast+lift-off-only"),
                  [Drive(window(cycles.load_cycle("us06"), 0.0, 200.0))], car)
    own = _summary(ev, "no-regen")
    assert 0.0 < own["pedal_map_deviation_mps2"] < 0.06, own["pedal_map_deviation_mps2"]
    assert 0.0 < own["lift_off_deviation_mps2"] < 0.06, own["lift_off_deviation_mps2"]
    for added in ("proportional-0.4", "constant-0.1", "coast"):
        assert _summary(ev, added)["pedal_map_deviation_mps2"] > own["pedal_map_deviation_mps2"] + 0.1, added
    # coast regen released at the brake pedal: the pedal map cannot see it (it charged at a "perfect" pedal
    # feel and dominated proportional-0.4 on the thesis car); the lift-off part and the feel axis do
    lift = _summary(ev, "coast+lift-off-only")
    assert lift["energy_saved_share"] > 1.0
    assert lift["pedal_map_deviation_mps2"] < own["pedal_map_deviation_mps2"] + 0.05
    assert lift["lift_off_deviation_mps2"] > own["lift_off_deviation_mps2"] + 0.1
    assert lift["feel_deviation_mps2"] > own["feel_deviation_mps2"] + 0.1


def test_reward_terms_sum_to_the_metric_totals(evaluation):
    w = RewardWeights()
    for r in evaluation.per_drive:
        assert w.episode_return(r) == pytest.approx(r["episode_return"], rel=1e-9, abs=1e-9), (r["policy"], r["drive"])
    for r in evaluation.summary:
        assert w.episode_return(r) == pytest.approx(r["episode_return"], rel=1e-9)
    if evaluation.car == "bev-compact":  # its rear regen brakes the rear alone: the R13 term is in every sum
        assert all(r["rear_adhesion_excess_s"] > 0.0 for r in evaluation.summary)


def test_evaluate_return_is_the_sum_of_the_env_rewards(evaluation):
    """The single env on the evaluation's first drive with the same strategy and seed gives, step by step, the
    rewards that evaluate summed (envs of one batch share nothing)."""
    from agents.registry import make_policy

    env = gym.make("RegenBrakingBEV-v0" if evaluation.car == "bev-compact" else "RegenBraking-v0",
                   suite=drives()[:1], randomisation=Randomisation.none(), seed=0,
                   max_episode_steps=100_000)  # the whole 150 s drive, not the registered 120 s
    obs, _ = env.reset(seed=0, options={"drive": 0})
    policy = make_policy(POLICIES[0]).bind(env.unwrapped.control_spec, 1)
    total, done = 0.0, False
    while not done:
        obs, r, term, trunc, _ = env.step(policy.act(obs[None, :].astype(np.float64))[0])
        total += r
        done = term or trunc
    assert total == pytest.approx(_rows(evaluation, POLICIES[0])[0]["episode_return"], rel=1e-9)


def test_runs_off_the_trace_are_greyed_in_the_plot(evaluation, tmp_path):
    from matplotlib.image import imread

    assert any(not r["valid"] for r in evaluation.summary) or evaluation.car == "bev-compact"
    path = evaluation.write(tmp_path)["plot"]
    assert imread(path).shape[0] > 100


class _SB3Policy:
    """A trained stable-baselines3 model as an regen_env.policy.Policy (deterministic actions)."""

    name = "ppo"

    def __init__(self, model) -> None:
        self.model = model

    def bind(self, spec: ControlSpec, n_envs: int) -> _SB3Policy:
        return self

    def reset(self, mask=None) -> None:
        pass

    def act(self, obs: np.ndarray) -> np.ndarray:
        return np.asarray(self.model.predict(obs.astype(np.float32), deterministic=True)[0], dtype=np.float64)


def test_a_minute_of_ppo_finds_no_negative_consumption():
    """Issue 8's free energy: PPO found negative consumption on the thesis car within minutes. With one energy
    account and the trace as a constraint, what PPO learns in a short run consumes energy on flat drives, and
    no training episode charges the battery from nothing (flat windows only, so no descent pays it)."""
    import torch
    from stable_baselines3 import PPO

    from regen_env.sb3 import SB3VecEnv

    torch.set_num_threads(1)
    v = gym.make_vec("RegenBraking-v0", num_envs=4, vectorization_mode="vector_entry_point", suite=drives(),
                     max_episode_steps=400, seed=3)
    venv = SB3VecEnv(v)
    model = PPO("MlpPolicy", venv, n_steps=256, batch_size=256, n_epochs=4, learning_rate=1e-3, device="cpu",
                seed=0, verbose=0)
    model.learn(total_timesteps=12_288)
    ev = evaluate([_SB3Policy(model)], drives(), "saab-93-ehb")
    for r in ev.per_drive:
        assert r["consumption_kwh_per_100km"] > 3.0, r["drive"]
        m = episode_metrics(ev.traces["ppo"][ev.suite.index(r["drive"])])
        assert m["energy_kwh"] == pytest.approx(r["energy_kwh"])
