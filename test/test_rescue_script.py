"""scripts/rescue_analysis.py: H-control's score gap split into paired episode outcomes."""

from __future__ import annotations

import json
from pathlib import Path
from types import ModuleType

import builders
import pytest

from contingency_ros.episodes import EpisodeResult
from contingency_ros.evaluation import EvalSpec, evaluate
from contingency_ros.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
MODELS = ROOT / "models"


@pytest.fixture(scope="module")
def rescue() -> ModuleType:
    return builders.load_script("rescue_analysis")


def _ep(success: bool, score: float) -> EpisodeResult:
    return EpisodeResult(success, not success, score, round(-score / 0.1))


def test_decompose_pairs_episodes_and_prices_a_rescue_in_decisions(rescue: ModuleType) -> None:
    pi_star = [_ep(True, -1.2), _ep(True, -1.0), _ep(False, -5.4), _ep(False, -5.3),
               _ep(True, -1.1)]
    hcontrol = [_ep(True, -1.1), _ep(True, -1.3), _ep(True, -1.6), _ep(True, -1.4),
                _ep(False, -5.2)]
    d = rescue.decompose(pi_star, hcontrol, -0.1)
    assert d["both_succeed"] == 2
    assert d["pi_star_score_both"] == pytest.approx(-1.1)
    assert d["hcontrol_score_both"] == pytest.approx(-1.2)
    assert d["rescued"] == 2
    assert d["hcontrol_score_rescued"] == pytest.approx(-1.5)
    assert d["rescue_cost_decisions"] == pytest.approx(4.0)   # (-1.5 - -1.1) / -0.1
    assert d["pi_star_only_succeeds"] == 1


def test_decompose_refuses_unpaired_episodes(rescue: ModuleType) -> None:
    with pytest.raises(ValueError, match="unpaired"):
        rescue.decompose([_ep(True, -1.0)], [], -0.1)


def test_its_pi_star_and_hcontrol_match_contingency_eval(rescue: ModuleType,
                                                         capsys: pytest.CaptureFixture[str],
                                                         tmp_path: Path) -> None:
    out = tmp_path / "rescue.json"
    rc = rescue.main(["--seeds", "0", "--configs", "5", "--jobs", "1",
                      "--models", str(MODELS), "--json", str(out)])
    assert rc == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    result = json.loads(last)
    assert result == json.loads(out.read_text())
    assert set(result["controllers"]) == {"pi_star", "hcontrol_rbinit", "hcontrol_rbinit_go"}
    direct = evaluate(EvalSpec(load_scenario(), MODELS, (0,), 5,
                               ("pi_star", "hcontrol_rbinit")))["controllers"]
    for c in ("pi_star", "hcontrol_rbinit"):
        assert result["controllers"][c]["success_rate"] == pytest.approx(
            direct[c]["success_rate"])
        assert result["controllers"][c]["avg_score"] == pytest.approx(direct[c]["avg_score"])
    d = result["rescues"]["hcontrol_rbinit"]
    assert d["both_succeed"] + d["pi_star_only_succeeds"] == round(
        5 * result["controllers"]["pi_star"]["success_rate"])


def test_a_bad_override_is_refused_with_its_name(rescue: ModuleType,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    rc = rescue.main(["--set", "targets.cooperative.no_such_field=1", "--configs", "1"])
    assert rc == 2
    assert "no_such_field" in capsys.readouterr().err
