"""CLI misuse ends in one clear line and exit code 2, before any simulation runs (issue 8's edges)."""

from __future__ import annotations

import pytest

from regen_env.cli import main


def _one_line_error(capsys, *fragments: str) -> str:
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err
    assert len(err.splitlines()) == 1, err
    assert err.startswith("regen: error: ")
    for f in fragments:
        assert f in err, err
    return err


def test_evaluate_out_that_is_a_file_is_refused_before_the_rollout(tmp_path, capsys, monkeypatch):
    import regen_env.evaluate as E

    def no_rollout(*a, **k):
        raise AssertionError("the rollout ran")

    monkeypatch.setattr(E, "rollout", no_rollout)
    f = tmp_path / "results.txt"
    f.write_text("keep me")
    assert main(["evaluate", "--policies", "no-regen", "--suite", "wltc", "--out", str(f), "--quiet"]) == 2
    _one_line_error(capsys, "--out", "is a file")
    assert f.read_text() == "keep me"
    assert main(["demo", "--out", str(f / "sub"), "--quiet"]) == 2  # below a file: cannot be created
    _one_line_error(capsys, "--out", "cannot write")


def test_evaluate_policies_that_name_nothing_are_refused(tmp_path, capsys):
    assert main(["evaluate", "--policies", ",", "--out", str(tmp_path), "--quiet"]) == 2
    _one_line_error(capsys, "--policies", "no strategy named")
    assert main(["evaluate", "--policies", "no-regen,bogus", "--out", str(tmp_path), "--quiet"]) == 2
    _one_line_error(capsys, "bogus")


@pytest.mark.parametrize("period", ["0.0005", "-1", "nan"])
def test_evaluate_bad_control_period_is_refused(tmp_path, capsys, period):
    assert main(["evaluate", "--policies", "no-regen", "--suite", "wltc", "--control-period", period,
                 "--out", str(tmp_path), "--quiet"]) == 2
    _one_line_error(capsys, "control_period_s")


def test_simulate_huge_batch_is_refused_with_the_memory_it_needs(tmp_path, capsys):
    assert main(["simulate", "--n", "100000000", "--cycle", "wltc3b", "--out", str(tmp_path), "--quiet"]) == 2
    err = _one_line_error(capsys, "--n 100000000", "GiB", "MB per env")
    need = float(err.split("needs about ")[1].split(" GiB")[0])
    assert need > 100.0  # 1e8 envs of state and a WLTC's signal log


@pytest.mark.parametrize(("args", "fragment"), [(["--duration", "-1"], "--duration -1"),
                                                (["--duration", "0"], "--duration 0"),
                                                (["--n", "0"], "--n 0"),
                                                (["--log-period", "-0.1"], "--log-period")])
def test_simulate_bad_numbers_are_refused(tmp_path, capsys, args, fragment):
    assert main(["simulate", *args, "--out", str(tmp_path), "--quiet"]) == 2
    _one_line_error(capsys, fragment)
    assert not any(tmp_path.iterdir())  # nothing written


def test_simulate_out_that_is_a_file_is_refused(tmp_path, capsys):
    f = tmp_path / "x"
    f.write_text("")
    assert main(["simulate", "--duration", "1", "--out", str(f), "--quiet"]) == 2
    _one_line_error(capsys, "--out", "is a file")
