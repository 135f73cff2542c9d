"""One search-record schema (``mjxplan.records``): rows, resume keys, locked appends, plan
JSON, and the one-off conversion of earlier files."""

import csv
import math
import subprocess
import sys

import numpy as np
import pytest

from mjxplan import networks, records
from mjxplan.search import SearchResult


def _record(seed=3, ok=True, **kw):
    base = dict(env_seed=seed, gait="jump", size_ratio=0.5, method="dyn", adjust=True,
                alpha=0.2, beta=0.4, success=ok, iterations=4, verification_rollouts=2,
                verification_calls=2, wall_seconds=1.25, contact_error_cm=0.123 if ok else math.nan,
                plan=[[1, 2, 3, 4]] if ok else None, device="cpu", commit="abc")
    base.update(kw)
    return records.SearchRecord(**base)


def test_a_record_round_trips_through_its_row(tmp_path):
    path = tmp_path / "r.csv"
    robust = dict(plant="nominal", plants=16, plant_quorum=15, kinematics="paper",
                  plant_success=0.9375, networks="ideal")
    for r in (_record(**robust), _record(seed=4, ok=False)):
        records.append(path, r)
    back = records.records(path)
    assert back[0] == _record(**robust)
    assert math.isnan(back[1].plant_success) and back[1].plants == 1
    assert back[1].networks == "randomized"
    assert back[1].env_seed == 4 and not back[1].success and math.isnan(back[1].contact_error_cm)
    assert back[0].label == "dyn+adjust"
    with path.open() as f:
        assert tuple(next(csv.reader(f))) == records.FIELDS
    assert records.done_keys(path) == {_record(**robust).key(), _record(seed=4).key()}
    assert records.key(3, "jump", 0.5, "dyn", True, 0.2, 0.4) == _record().key()
    assert records.key(3, "jump", 0.5, "dyn", True, 0.2, 0.4, "nominal", 16, 15,
                       "paper", "ideal") == _record(**robust).key() != _record().key()


def test_from_result_records_the_outcome():
    res = SearchResult(True, np.array([[5, 6, 7, 8]]), np.zeros((1, 4, 3)), 7, 3, 2, 0.5,
                       0.0042, 2, plant_success=0.75, first_candidate_iteration=4)
    r = records.SearchRecord.from_result(res, 9, "trot", 0.7, "kin", False, 0, 0, "nominal", 4,
                                         3, "paper", "runs/mine", device="x")
    assert r.plan == [[5, 6, 7, 8]] and math.isclose(r.contact_error_cm, 0.42)
    assert r.networks == "runs/mine"
    assert (r.plants, r.plant_quorum, r.kinematics, r.plant_success) == (4, 3, "paper", 0.75)
    assert r.device == "x" and r.commit == records.commit()
    assert r.first_candidate_iteration == 4
    assert records.SearchRecord.from_row(dict(zip(records.FIELDS, r.row()))) == r
    doc = records.plan_json(res, {"stones": []}, {"env_seed": 9})
    assert doc["schema"] == records.PLAN_SCHEMA and doc["stones"] == [[5, 6, 7, 8]]


def test_unique_keeps_the_first_of_a_search_run_twice(tmp_path):
    path = tmp_path / "r.csv"
    records.append(path, _record(iterations=1))
    records.append(path, _record(iterations=9))
    rows = records.unique(records.read(path))
    assert len(rows) == 1 and rows[0]["iterations"] == "1"


_APPEND = """
import sys
from mjxplan import records
path, start = sys.argv[1], int(sys.argv[2])
for seed in range(start, start + 50):
    records.append(path, records.SearchRecord(seed, "jump", 0.5, "dyn", True, 0, 0, True, 1, 1,
                                              1, 0.1, 0.1))
"""


def test_concurrent_appends_lose_no_row(tmp_path):
    """Two processes append 50 records each to one file at the same time."""
    path = tmp_path / "r.csv"
    procs = [subprocess.Popen([sys.executable, "-c", _APPEND, str(path), str(s)])
             for s in (0, 50)]
    assert all(p.wait(timeout=120) == 0 for p in procs)
    rows = records.read(path)
    assert sorted(int(r["env_seed"]) for r in rows) == list(range(100))


def test_earlier_files_convert_once(tmp_path, capsys):
    sweep_v0 = tmp_path / "sweep.csv"
    sweep_v0.write_text("gait,size_ratio,stone_side_cm,method,adjust,alpha,beta,env_seed,"
                        "success,iterations,verification_rollouts,verification_calls,"
                        "wall_seconds,contact_error_cm,device\n"
                        "jump,0.5,7.00,dyn+adjust,True,0,0,3,1,2,1,1,0.5,0.2,cpu\n")
    cli_v0 = tmp_path / "cli.csv"
    cli_v0.write_text("env_seed,gait,size_ratio,method,adjust,alpha,beta,success,iterations,"
                      "verification_rollouts,verification_calls,wall_seconds,contact_error_cm,"
                      "plan\n0,trot,0.7,kin,False,0,0,0,5,0,0,1.0,,\n")
    before_plants = tmp_path / "v1.csv"           # the schema before plants
    before_plants.write_text(
        "env_seed,gait,size_ratio,stone_side_cm,method,adjust,alpha,beta,success,iterations,"
        "verification_rollouts,verification_calls,wall_seconds,contact_error_cm,plan,device,"
        "commit\n5,jump,0.5,7.00,dyn,True,0.2,0.4,1,9,1,1,0.4,0.21,\"[[1, 2, 3, 4]]\",cpu,"
        "abc\n")
    before_networks = tmp_path / "v2.csv"         # the schema before network sets
    before_networks.write_text(
        "env_seed,gait,size_ratio,stone_side_cm,method,adjust,alpha,beta,plant,plants,"
        "plant_quorum,kinematics,success,iterations,verification_rollouts,verification_calls,"
        "wall_seconds,contact_error_cm,plant_success,plan,device,commit\n"
        "6,jump,0.5,7.00,dyn,True,0.2,0.4,nominal,8,8,paper,0,24,24,24,90.0,,,,cpu,def\n")
    before_first = tmp_path / "v3.csv"            # the schema before the first candidate
    before_first.write_text(
        "env_seed,gait,size_ratio,stone_side_cm,method,adjust,alpha,beta,plant,plants,"
        "plant_quorum,kinematics,networks,success,iterations,verification_rollouts,"
        "verification_calls,wall_seconds,contact_error_cm,plant_success,plan,device,commit\n"
        "7,jump,0.5,7.00,dyn,True,0.2,0.4,nominal,8,6,paper,randomized,1,3,2,2,9.0,0.5,0.75,"
        "\"[[1, 2, 3, 4]]\",cpu,abc\n")
    before_hash = tmp_path / "v4.csv"             # the schema before the networks' fingerprint
    header = ",".join(records._RECORDS_V4)
    before_hash.write_text(
        f"{header}\n"
        "8,jump,0.5,7.00,dyn,True,0.2,0.4,nominal,1,1,paper,randomized,1,3,1,2,2,9.0,0.5,1.0,"
        "\"[[1, 2, 3, 4]]\",cpu,\n"
        "9,jump,0.5,7.00,kin,True,0.2,0.4,nominal,1,1,paper,randomized,1,3,1,2,2,9.0,0.5,1.0,"
        "\"[[1, 2, 3, 4]]\",cpu,abc\n"
        "10,jump,0.5,7.00,kin,False,0.2,0.4,nominal,1,1,paper,randomized,0,3,,2,2,9.0,,,,cpu,"
        "abc\n")
    with pytest.raises(ValueError, match="python -m mjxplan.records upgrade"):
        records.read(sweep_v0)
    assert records.main(["upgrade", str(sweep_v0), str(cli_v0), str(before_plants),
                         str(before_networks), str(before_first), str(before_hash)]) == 0
    # no commit: its set's files as they are now; a commit git does not know: unknown; no
    # networks loaded (kin without adjustment): none
    f, g, h = records.records(before_hash)
    assert f.networks_hash == networks.fingerprint("jump", "randomized", "dyn", True) != ""
    assert (g.networks_hash, h.networks_hash) == ("", "")
    a, = records.records(sweep_v0)
    assert a.networks_hash == networks.fingerprint("jump", "ideal", "dyn", True)
    assert (a.method, a.adjust, a.env_seed, a.plan) == ("dyn", True, 3, None)
    # searches before plants verified on the ideal plant alone, in the compact envelope
    assert (a.plant, a.plants, a.plant_quorum, a.kinematics) == ("ideal", 1, 1, "compact")
    c, = records.records(before_plants)
    assert (c.plan, c.commit, c.plant, c.plants) == ([[1, 2, 3, 4]], "abc", "ideal", 1)
    assert math.isnan(c.plant_success)
    # every search before network sets used the networks trained on the ideal plant
    assert a.networks == c.networks == "ideal"
    d, = records.records(before_networks)
    assert (d.plant, d.plants, d.kinematics, d.networks, d.success) == ("nominal", 8, "paper",
                                                                        "ideal", False)
    e, = records.records(before_first)
    assert (e.iterations, e.first_candidate_iteration, e.networks) == (3, None, "randomized")
    b, = records.records(cli_v0)
    assert b.method == "kin" and not b.success and b.size_ratio == 0.7
    assert records.upgrade(cli_v0) == 0                       # already converted
    bad = tmp_path / "bad.csv"
    bad.write_text("a,b\n1,2\n")
    assert records.main(["upgrade", str(bad)]) == 2
    assert "unknown CSV header" in capsys.readouterr().err
