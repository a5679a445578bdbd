"""The step runner's timing: wall seconds and the CPU steal of each step."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from models.training.its_schedule import Step
from pipeline.its.runner import cpu_ticks, progress_line, run_step, steal_fraction

# /proc/stat's first line: user nice system idle iowait irq softirq steal guest guest_nice
BEFORE = "cpu  300 10 90 500 20 5 5 70 40 0\ncpu0 1 2 3 4 5 6 7 8 9 10\n"
AFTER = "cpu  600 10 190 700 20 5 5 470 80 0\n"


def _stat(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "stat"
    path.write_text(text, encoding="ascii")
    return path


def test_ticks_are_steal_and_the_sum_of_the_first_eight_columns(tmp_path: Path) -> None:
    # 300+10+90+500+20+5+5+70 = 1000; guest (40) is inside user already.
    assert cpu_ticks(_stat(tmp_path, BEFORE)) == (70, 1000)


@pytest.mark.parametrize(
    "text",
    ["", "intr 1 2 3\n", "cpu  1 2 3\n", "cpu  1 2 3 4 5 6 7 x\n"],
    ids=["empty", "no cpu line first", "no steal column", "not a number"],
)
def test_no_usable_counters_give_none(tmp_path: Path, text: str) -> None:
    assert cpu_ticks(_stat(tmp_path, text)) is None


def test_a_missing_file_gives_none(tmp_path: Path) -> None:
    assert cpu_ticks(tmp_path / "absent") is None


def test_steal_fraction_by_hand() -> None:
    # 400 of the 1 000 ticks between the readings went to other guests.
    assert steal_fraction((70, 1000), (470, 2000)) == pytest.approx(0.4)
    assert steal_fraction((70, 1000), (70, 1000)) is None  # no tick passed
    assert steal_fraction(None, (470, 2000)) is None
    assert steal_fraction((70, 1000), None) is None


class _Backend:
    """A backend whose one step changes the counters, as the kernel would."""

    def __init__(self, stat: Path, after: str) -> None:
        self.stat, self.after = stat, after

    def train_upper(self, step: Step) -> dict[str, float]:
        self.stat.write_text(self.after, encoding="ascii")
        return {"upper/objective": 12.5}


def test_a_step_records_its_steal_and_the_progress_line_shows_it(tmp_path: Path) -> None:
    stat = _stat(tmp_path, BEFORE)
    step = Step(0, "train_upper", "alternate", 1)
    metrics = run_step(_Backend(stat, AFTER), step, stat)  # type: ignore[arg-type]
    assert metrics["upper/objective"] == 12.5
    assert metrics["time/train_upper_s"] >= 0
    assert metrics["time/train_upper_steal_fraction"] == pytest.approx(0.4)
    assert "(CPU steal 40%" in progress_line(step, 10, metrics)


def test_little_steal_stays_off_the_progress_line(tmp_path: Path) -> None:
    stat = _stat(tmp_path, BEFORE)
    quiet = "cpu  600 10 190 1090 20 5 5 80 80 0\n"  # 10 of 1 000 ticks stolen
    step = Step(0, "train_upper", "alternate", 1)
    metrics = run_step(_Backend(stat, quiet), step, stat)  # type: ignore[arg-type]
    assert metrics["time/train_upper_steal_fraction"] == pytest.approx(0.01)
    assert "steal" not in progress_line(step, 10, metrics)


def test_without_counters_a_step_has_no_steal_metric(tmp_path: Path) -> None:
    absent = tmp_path / "absent"
    step = Step(0, "train_upper", "alternate", 1)
    metrics = run_step(_Backend(tmp_path / "elsewhere", AFTER), step, absent)  # type: ignore[arg-type]
    assert set(metrics) == {"upper/objective", "time/train_upper_s"}


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc/stat is Linux's")
def test_this_machine_gives_counters() -> None:
    ticks = cpu_ticks()
    assert ticks is not None
    steal, total = ticks
    assert 0 <= steal <= total
