"""What an ITS run registers and records: the best greedy validation so far
(``best_val_improved``, the ``@best-val`` alias), and the record of registered
versions mended from the registry on resume (``missing_registrations``): a stop
during a registration can leave MLflow holding a version the record never listed."""

from __future__ import annotations

from pipeline.tracking.run_tracker import best_val_improved, missing_registrations

VAL = "upper/val_greedy_objective"


def _upper(val: float | None) -> dict[str, object]:
    return {"kind": "train_upper"} if val is None else {"kind": "train_upper", VAL: val}


def test_the_first_validation_of_a_run_is_its_best() -> None:
    assert best_val_improved([], {VAL: 60.1})
    # A row of another kind holds no validation.
    assert best_val_improved([{"kind": "train_lower", "lower/objective": 15.0}], {VAL: 1.0})


def test_only_a_validation_above_every_earlier_one_is_best() -> None:
    history = [_upper(60.1), {"kind": "refresh_baseline"}, _upper(61.4), _upper(61.2)]
    assert not best_val_improved(history, {VAL: 61.3})
    assert not best_val_improved(history, {VAL: 61.4})  # a tie keeps the older version
    assert best_val_improved(history, {VAL: 61.41})


def test_a_step_without_validation_is_never_best() -> None:
    assert not best_val_improved([_upper(None)], {"upper/objective": 70.0})
    assert best_val_improved([_upper(None)], {VAL: 50.0})


def _entry(version: str, step: int | None, why: str) -> dict[str, object]:
    return {"name": "m", "version": version, "step": step, "why": why}


def _version(version: str, **tags: str) -> dict[str, object]:
    return {"name": "m", "version": version, "tags": tags}


def test_a_complete_record_is_left_as_it_is() -> None:
    record = [_entry("1", 13, "baseline improvement"), _entry("2", 20, "lower improvement")]
    versions = [_version("1", step="13", why="baseline improvement"), _version("2", step="20")]
    assert missing_registrations(record, versions) == record


def test_a_version_the_record_lacks_is_added_in_version_order() -> None:
    record = [_entry("11", 92, "lower improvement")]
    versions = [
        _version("10", step="88", why="baseline improvement"),
        _version("11", step="92", why="lower improvement"),
        _version("12", step="96", why="lower improvement"),
    ]
    assert missing_registrations(record, versions) == [
        _entry("10", 88, "baseline improvement"),
        _entry("11", 92, "lower improvement"),
        _entry("12", 96, "lower improvement"),
    ]


def test_a_version_stopped_before_its_tags_were_set_says_so() -> None:
    # register_model sets the tags after MLflow has created the version.
    assert missing_registrations([], [_version("3")]) == [
        _entry("3", None, "stopped during its registration")
    ]


def test_versions_sort_as_numbers_not_text() -> None:
    got = missing_registrations([_entry("9", 9, "a")], [_version("10", step="10", why="b")])
    assert [r["version"] for r in got] == ["9", "10"]
