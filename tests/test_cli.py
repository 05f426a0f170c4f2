"""The command line: validate passes every thesis row but those docs/plant.md explains; simulate writes its table
and plot."""

import json

import numpy as np
import pyarrow.parquet as pq

from regen.cli import main


def test_validate_json_rows_pass_but_the_documented_ones(capsys):
    rc = main(["validate", "--json"])
    rows = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert all({"check", "thesis", "ours", "unit", "tolerance", "pass", "kind", "source", "reason"} <= set(r)
               for r in rows)
    assert {r["kind"] for r in rows} == {"fitted", "predicted"}
    assert all(r["source"] and r["reason"] for r in rows)
    names = " ".join(r["check"] for r in rows)
    for needle in ("reaction", "rise", "release", "one corner", "four corners", "lumped vs pie", "radial",
                   "1.90", "1.88", "1.95", "measured torque", "low temperature", "medium temperature",
                   "torque estimate error", "stopping distance", "ch. 7"):
        assert needle in names
    # the thesis car: every row applies
    assert all(r["pass"] is not None for r in rows)
    # with ABS no wheel stays locked, on any surface (thesis 2.2)
    locked = [r for r in rows if "stays locked" in r["check"]]
    assert len(locked) == 4 and all(r["pass"] for r in locked), locked
    # only rows docs/plant.md explains may fail (the model honestly differs there)
    failed = [r for r in rows if r["pass"] is False]
    assert all(any(k in r["check"] for k in (
        "constant mu", "stopping distance", "EHB brakes, mu(T) and heat model",
        "ch. 7")) for r in failed), failed
    assert rc == (1 if failed else 0)


def test_simulate_writes_csv_parquet_png(tmp_path, capsys):
    rc = main(["simulate", "--cycle", "stop:v0_mps=20,decel_mps2=4", "--n", "2", "--out", str(tmp_path),
               "--json", "--quiet"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert len(out["summary"]) == 2
    table = pq.read_table(out["parquet"])
    assert set(np.unique(table.column("env").to_numpy())) == {0, 1}
    speed = table.column("speed_mps").to_numpy()
    assert np.all(np.isfinite(speed)) and speed.max() > 19.0 and speed[-1] < 0.1
    assert table.schema.field("speed_mps").metadata[b"unit"] == b"m/s"
    header = open(out["csv"], encoding="utf-8").readline().strip().split(",")
    assert header[:3] == ["env", "time_s", "speed_mps"]
    png = open(out["plot"], "rb").read(8)
    assert png.startswith(b"\x89PNG")


def test_bad_preset_is_refused_with_a_message(capsys):
    rc = main(["simulate", "--preset", "no-such-car", "--quiet"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "no-such-car" in err and "saab-93-ehb" in err
