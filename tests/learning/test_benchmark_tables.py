"""benchmarks/learning.py: the curve rows name the fast mode's perception."""

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _module():
    # benchmarks/learning.py would shadow the learning package if imported by name.
    spec = importlib.util.spec_from_file_location("bench_learning", ROOT / "benchmarks/learning.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _summary(perception=None):
    planner = {
        "first_trial_mean_pushes": 10.0,
        "last10_mean_pushes": 8.0,
        "last10_std_pushes": 1.0,
        "solved_share": 1.0,
        "wall_time_per_trial_s": 1.0,
        "curve_mean": [10.0, 8.0],
    }
    meta = {"structure": "RP", "runs": 1, "trials": 2, "max_pushes": 40}
    if perception is not None:
        meta["perception"] = perception
    return {"RP": {"learned": planner, "random": planner}, "_meta": meta}


def test_curve_rows_name_the_perception(capsys):
    mod = _module()
    rows = mod.curve_rows({"curve_RP": _summary(), "curve_RP_incremental": _summary("incremental")})
    assert [r["perception"] for r in rows] == ["whole", "incremental"]  # old files: whole
    mod.print_tables(rows, [])
    assert "incremental" in capsys.readouterr().out
