"""CLI misuse ends in one clear line and exit code 2, before any simulation runs (issue 8's edges)."""

from __future__ import annotations

import pytest

from regen.cli import main


def _one_line_error(capsys, *fragments: str) -> str:
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err
    assert len(err.splitlines()) == 1, err
    assert err.startswith("regen: error: ")
    for f in fragments:
        assert f in err, err
    return err


def test_evaluate_out_that_is_a_file_is_refused_before_the_rollout(tmp_path, capsys, monkeypatch):
    import agents.evaluate as E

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


def _i3_folder(tmp_path, *bad: str):
    """A folder of a short good BMW i3 log (30 s of the excerpt) and the named bad ones: 'naninf' (a 'nan'
    cell), 'fast' (a 9000 km/h sample)."""
    from pathlib import Path

    lines = (Path(__file__).parent / "data" / "bmw_i3_excerpt.csv").read_bytes().decode("latin-1").splitlines(True)
    lines = lines[:301]
    folder = tmp_path / "logs"
    folder.mkdir()
    (folder / "good.csv").write_bytes("".join(lines).encode("latin-1"))
    for name, (r, col, cell) in {"naninf": (101, 7, "nan"), "fast": (200, 1, "9000")}.items():
        if name in bad:
            f = lines[r].split(";")
            f[col] = cell
            (folder / f"{name}.csv").write_bytes("".join(lines[:r] + [";".join(f)] + lines[r + 1:]).encode("latin-1"))
    return folder


def test_replay_folder_skips_unreadable_files_with_the_reason(tmp_path, capsys):
    import json

    folder = _i3_folder(tmp_path, "naninf", "fast")
    assert main(["replay", "--log", str(folder), "--format", "bmw-i3", "--json"]) == 0
    cap = capsys.readouterr()
    out = json.loads(cap.out.strip().splitlines()[-1])
    assert [r["log"] for r in out["logs"]] == ["good"]
    reasons = {s["file"]: s["reason"] for s in out["skipped"]}
    assert set(reasons) == {str(folder / "fast.csv"), str(folder / "naninf.csv")}
    assert "'nan' is not a finite number" in reasons[str(folder / "naninf.csv")]
    assert "9000 km/h" in reasons[str(folder / "fast.csv")]
    warned = [ln for ln in cap.err.splitlines() if ln.startswith("regen replay: skipped")]
    assert sorted(ln.split()[3].rstrip(":") for ln in warned) == sorted(reasons)  # once per file
    assert main(["replay", "--log", str(folder), "--format", "bmw-i3"]) == 0
    text = capsys.readouterr().out
    assert f"skipped {folder / 'naninf.csv'}: row 101" in text and f"skipped {folder / 'fast.csv'}: row 200" in text


def test_replay_strict_or_no_usable_file_is_an_error(tmp_path, capsys):
    folder = _i3_folder(tmp_path, "naninf")
    assert main(["replay", "--log", str(folder), "--format", "bmw-i3", "--strict"]) == 2
    _one_line_error(capsys, "naninf.csv", "row 101", "'nan' is not a finite number")
    (folder / "good.csv").unlink()
    assert main(["replay", "--log", str(folder), "--format", "bmw-i3"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == f"regen: error: {folder}: no usable log (1 skipped)"


def test_simulate_file_names_keep_the_whole_scenario_spec(tmp_path, capsys):
    import json

    names = {}
    for spec in ("stop:v0_mps=27.8,decel_mps2=5", "stop:v0_mps=27.8,decel_mps2=4", "downhill:grade=-0.5",
                 "downhill"):
        assert main(["simulate", "--cycle", spec, "--duration", "0.2", "--out", str(tmp_path), "--json",
                     "--quiet"]) == 0
        out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
        names[spec] = [out[k].rsplit("/", 1)[1] for k in ("csv", "parquet", "plot")]
    assert names["stop:v0_mps=27.8,decel_mps2=5"] == [f"saab-93-ehb_stop_v0_mps=27.8,decel_mps2=5.{x}"
                                                       for x in ("csv", "parquet", "png")]
    assert names["downhill:grade=-0.5"][0] == "saab-93-ehb_downhill_grade=-0.5.csv"
    files = [n for v in names.values() for n in v]
    assert len(set(files)) == len(files) == len(list(tmp_path.iterdir()))  # none overwritten


def test_a_data_warning_reads_as_one_line_without_the_projects_source(tmp_path):
    import subprocess
    import sys

    f = tmp_path / "dup.csv"
    f.write_text("Time [s];Velocity [km/h];Velocity [km/h];Battery Voltage [V];Battery Current [A]\n"
                 + "".join(f"{i / 10};{i};{i};390;{i}\n" for i in range(30)))
    r = subprocess.run([sys.executable, "-m", "regen.cli", "replay", "--preset", "bev-compact", "--log", str(f),
                        "--format", "bmw-i3", "--json"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if "Velocity" in ln or "read_" in ln]
    assert lines == [f"regen: warning: {f}: column 3 'Velocity [km/h]' repeats signal 'speed_mps' of column "
                     "'Velocity [km/h]': ignored"], r.stderr


def test_an_unknown_strategy_names_the_flag_that_gave_it(capsys):
    assert main(["evaluate", "--policies", "no-regen,bogus"]) == 2
    assert "regen: error: --policies 'bogus': unknown strategy 'bogus'; known:" in capsys.readouterr().err


def test_only_the_projects_own_warnings_are_reworded():
    from pathlib import Path

    import vehicle.logs
    from regen.cli import _plain_warning

    ours = _plain_warning("bad cell", UserWarning, vehicle.logs.__file__, 10)
    theirs = _plain_warning("deprecated", UserWarning, str(Path("/opt/site-packages/gymnasium/core.py")), 10)
    assert ours == "regen: warning: bad cell\n"
    assert "UserWarning: deprecated" in theirs and "gymnasium/core.py:10" in theirs
