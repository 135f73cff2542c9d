"""benchmarks.search's resume guard: a variant's directory holds one set of search budgets."""

import json

import pytest

from benchmarks import search as bench


def test_budget_written_then_enforced(tmp_path):
    out = tmp_path / "v"
    bench.check_budget(out, {"max_rollouts": 32})
    assert json.loads((out / "budget.json").read_text()) == {"max_rollouts": 32}
    bench.check_budget(out, {"max_rollouts": 32})              # the same budget resumes
    with pytest.raises(SystemExit, match="max_rollouts 32.*max_idle_iterations 2000"):
        bench.check_budget(out, {"max_rollouts": 32, "max_idle_iterations": 2000})
    with pytest.raises(SystemExit, match=r"\(defaults\)"):
        bench.check_budget(out, {})


def test_unreadable_budget_is_one_line_error(tmp_path):
    (tmp_path / "budget.json").write_text("{not json")
    with pytest.raises(SystemExit, match="unreadable"):
        bench.check_budget(tmp_path, {})
