"""The generated section that sets IBA against the paper's own DistBug in the paper's terms."""

from __future__ import annotations

from rover_iba.bench.report import PAPER_IBA_OVER_DISTBUG, paper_comparison_section
from rover_iba.bench.suite import RunRecord


def _paper_run(algorithm: str, time_s: float, outcome: str = "reached") -> RunRecord:
    return RunRecord(world="paper", algorithm=algorithm, sensors="lidar72", outcome=outcome,
                     path_length_m=time_s * 0.44, time_s=time_s, optimal_length_m=54.6,
                     straight_line_m=52.8, min_clearance_m=0.3, steps=int(time_s * 10),
                     planner_step_ms_p50=0.1, planner_step_ms_p99=0.5, trajectory_file=None,
                     reachable=True, noise_sigma_frac=0.0, dropout_prob=0.0, seed=0,
                     wall_time_s=1.0, note="", path_ratio=None)


def test_the_section_gives_times_factors_and_the_ratio_against_the_paper_s() -> None:
    # 52.8 m at 0.44 m/s is 120 s without obstacles, the paper's own figure.
    records = [_paper_run("distbug", 140.0), _paper_run("iba", 150.0),
               _paper_run("distbug-paper", 180.0)]
    text = "\n".join(paper_comparison_section(records, 0.44))
    assert "| lidar72 | no obstacle | 120 | 120.0 | 1.00 | 1.00 |" in text
    assert "| lidar72 | DistBug, the paper's rule (`distbug-paper`) | 179 | 180.0 | 1.49 | 1.50 |" in text
    assert "| lidar72 | IBA (`iba`) | 162 | 150.0 | 1.35 | 1.25 |" in text
    assert f"= {150 / 180:.3f} against the paper's {PAPER_IBA_OVER_DISTBUG:.3f}: not reproduced" in text
    assert "DistBug here is +1% off the paper's, IBA -7%." in text
    assert f"against `distbug` it is {150 / 140:.3f}" in text


def test_a_ratio_within_the_tolerance_counts_as_reproduced() -> None:
    records = [_paper_run("iba", 163.0), _paper_run("distbug-paper", 180.0)]
    assert ": reproduced" in "\n".join(paper_comparison_section(records, 0.44))


def test_a_run_that_did_not_reach_shows_its_outcome_and_no_ratio() -> None:
    records = [_paper_run("iba", 150.0), _paper_run("distbug-paper", 400.0, "unreachable")]
    text = "\n".join(paper_comparison_section(records, 0.44))
    assert "| 179 | unreachable | 1.49 | – |" in text
    assert "reproduced" not in text


def test_no_section_without_the_paper_s_distbug() -> None:
    assert paper_comparison_section([_paper_run("iba", 150.0)], 0.44) == []
