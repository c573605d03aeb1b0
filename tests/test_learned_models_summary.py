"""benchmarks/learned_models.py's target check: medians over all seeds, a seed short of the threshold beyond the budget."""

import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import learned_models


def record(*episodes: float) -> dict:
    return {"episodes_to_naf_threshold": list(episodes)}


def test_median_counts_unreached_seeds_as_beyond_the_budget() -> None:
    assert learned_models.median_episodes(record(10, 30, 20)) == 20
    assert learned_models.median_episodes(record(10, math.nan, 20)) == 20  # the median seed reached it
    assert learned_models.median_episodes(record(10, math.nan, math.nan)) == math.inf
    assert math.isnan(learned_models.median_episodes(None))


def test_speed_up_and_its_lower_bound() -> None:
    records = {"naf": record(30, math.nan, 40), "true": record(10, 20, 30), "tvlg": record(math.nan, 25, math.nan)}
    assert learned_models.speed_up(records, "true") == 2.0  # 40 / 20
    assert math.isnan(learned_models.speed_up(records, "tvlg"))  # its median seed did not reach it
    assert learned_models.speed_up_cell(records, "true", 2.0, 40) == "2.00"
    assert learned_models.speed_up_cell(records, "tvlg", math.nan, 40) == "nan"
    slow_naf = {"naf": record(math.nan, math.nan, 30), "true": record(10, 20, 30)}
    assert math.isnan(learned_models.speed_up(slow_naf, "true"))
    assert learned_models.speed_up_cell(slow_naf, "true", math.nan, 40) == "> 2.00"  # NAF's median beyond 40 episodes
    assert learned_models.episodes_cell(math.inf, 40) == "> 40"


def test_rollout_length_suffix_and_the_tvlg_rows() -> None:
    import acceleration

    assert acceleration.rollout_length("naf_imr_tvlg_tau_l3", 10) == 3
    assert acceleration.rollout_length("naf_imr_tvlg_tau", 10) == 10
    assert acceleration.rollout_length("naf_ilqg0.5", 10) == 10  # "ilqg0.5" is no length
    assert acceleration.parse("naf_imr_tvlg_tau_l1") == ("naf", "tvlg", 0.0, 0.0)
    variants = ["naf", "naf_imr_tvlg", "naf_imr_tvlg_tau_l3", "naf_imr_tvlg_ilqg0.5_tau", "naf_imr_tvlg_tau", "naf_imr_tau"]
    # iLQG-x alone first, then ImR from TVLG: l = 3 before l = 10, with iLQG-x after without
    assert learned_models.tvlg_rows([*variants, "naf_ilqg0.5"]) == [
        "naf_ilqg0.5",
        "naf_imr_tvlg_tau_l3",
        "naf_imr_tvlg_tau",
        "naf_imr_tvlg_ilqg0.5_tau",
    ]
    assert learned_models.tvlg_rows(["naf", "naf_imr_tvlg"]) == ["naf_imr_tvlg"]
    # _stop<N>: imagination off after N real episodes, beside the rollout length
    assert acceleration.imagination_stop("naf_imr_tvlg_tau_stop30") == 30
    assert acceleration.imagination_stop("naf_imr_tvlg_tau_l3") is None
    assert acceleration.rollout_length("naf_imr_tvlg_tau_l3_stop30", 10) == 3
    rows = learned_models.tvlg_rows(["naf_imr_tvlg_tau_stop30", "naf_imr_tvlg_tau", "naf_imr_tvlg_tau_l1"])
    assert rows == ["naf_imr_tvlg_tau_l1", "naf_imr_tvlg_tau", "naf_imr_tvlg_tau_stop30"]


def test_summary_line_recovers_the_share_of_the_true_models_gain() -> None:
    # NAF 60 episodes, the true model 20 (r_true = 1/3), the row 40 (r = 2/3): the bound (1 + 1/3) / 2 = 2/3 is met
    # exactly, half of the true model's 40 saved episodes
    records = {"naf": record(60, 60, 70), "naf_imr_tau": record(20, 20, 30), "naf_ilqg0.5": record(40, 40, 45)}
    line = learned_models.summary_line("Peg", records, "naf_ilqg0.5", "naf_imr_tau", 80)
    assert line == ["Peg", "NAF + iLQG-0.5 (TVLG)", "60", "40", "1.50", "3.00", "0.67", "0.50", "met"]
    records["naf_ilqg0.5"] = record(50, 45, 45)  # 45 / 60 = 0.75 > 2/3: a quarter of the saving
    line = learned_models.summary_line("Peg", records, "naf_ilqg0.5", "naf_imr_tau", 80)
    assert line[4:] == ["1.33", "3.00", "0.67", "0.37", "missed"]
    records["naf_ilqg0.5"] = record(30, 30, 40)  # 30 / 60: three quarters of the saving
    assert learned_models.summary_line("Peg", records, "naf_ilqg0.5", "naf_imr_tau", 80)[6:] == ["0.67", "0.75", "met"]
    records["naf_ilqg0.5"] = record(math.nan, math.nan, 45)  # its median seed beyond the budget
    assert learned_models.summary_line("Peg", records, "naf_ilqg0.5", "naf_imr_tau", 80)[3:] == [
        "> 80",
        "nan",
        "3.00",
        "0.67",
        "nan",
        "missed",
    ]
