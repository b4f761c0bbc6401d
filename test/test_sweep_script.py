"""scripts/sweep_scenario.py: a grid of scenario values, each evaluated with the policies."""

from __future__ import annotations

import csv
from pathlib import Path
from types import ModuleType

import builders
import pytest

from contingency_ros.evaluation import EvalSpec, evaluate
from contingency_ros.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
MODELS = ROOT / "models"
FIELD = "targets.cooperative.yield_range_m"


@pytest.fixture(scope="module")
def sweep() -> ModuleType:
    return builders.load_script("sweep_scenario")


def test_each_grid_point_is_one_row_equal_to_its_own_evaluation(sweep: ModuleType,
                                                                tmp_path: Path) -> None:
    out = tmp_path / "sweep.csv"
    rc = sweep.main(["--grid", f"{FIELD}=25,60", "--grid", "targets.cooperative.yield_speed_mps=2",
                     "--seeds", "0", "--configs", "6", "--controllers", "pi_star",
                     "--jobs", "1", "--models", str(MODELS), "--out", str(out)])
    assert rc == 0
    rows = list(csv.DictReader(out.open()))
    assert [float(r[FIELD]) for r in rows] == [25.0, 60.0]
    assert list(rows[0]) == [FIELD, "targets.cooperative.yield_speed_mps",
                             "pi_star_success_rate", "pi_star_avg_score",
                             "pi_star_collision_rate"]
    for row in rows:
        scenario = load_scenario().replace(**{FIELD: float(row[FIELD]),
                                              "targets.cooperative.yield_speed_mps": 2.0})
        direct = evaluate(EvalSpec(scenario, MODELS, (0,), 6, ("pi_star",), None,
                                   allow_other_scenario=True))["controllers"]["pi_star"]
        assert float(row["pi_star_success_rate"]) == pytest.approx(direct["success_rate"],
                                                                   abs=1e-4)
        assert float(row["pi_star_collision_rate"]) == pytest.approx(direct["collision_rate"],
                                                                     abs=1e-4)


@pytest.mark.parametrize(("grid", "named"), [
    ("targets.cooperative.no_such_field=1", "no_such_field"),
    ("targets.count=0", "targets.count"),
    (f"{FIELD}", "FIELD=V1,V2"),
])
def test_a_bad_grid_is_refused_before_any_evaluation(sweep: ModuleType, tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str],
                                                     grid: str, named: str) -> None:
    out = tmp_path / "sweep.csv"
    assert sweep.main(["--grid", grid, "--out", str(out)]) == 2
    assert named in capsys.readouterr().err
    assert not out.exists()
