"""Algorithm 1 as data, against hand-written expectations for U4 and U6."""

from __future__ import annotations

import pytest

from models.training.its_schedule import ITSConfig, Step, its_schedule, paper_its_config


def _compact(steps: list[Step]) -> list[str]:
    """One token per step: P (pretrain), U<e>, G<e>, L<e>.<slice>, R<e>."""
    out = []
    for s in steps:
        out.append(
            {
                "pretrain_lower": "P",
                "train_upper": f"U{s.epoch}",
                "generate_lower_data": f"G{s.epoch}",
                "train_lower": f"L{s.epoch}.{s.slice_index}",
                "refresh_baseline": f"R{s.epoch}",  # R0: after pre-training
            }[s.kind]
        )
    return out


def test_u4_paper_schedule_first_epochs():
    steps = list(its_schedule(paper_its_config(4, epochs=10)))
    assert _compact(steps) == (
        ["P"] * 5
        + ["R0"]
        + ["U1", "U2", "U3", "U4", "G4", "L4.0", "L4.1", "L4.2", "L4.3", "R4"]
        + ["U5", "U6", "U7", "U8", "G8", "L8.0", "L8.1", "L8.2", "L8.3", "R8"]
        + ["U9", "G9", "L9.0", "R9", "U10", "G10", "L10.0", "R10"]
    )
    assert {s.phase for s in steps if s.epoch in range(1, 9)} == {"intensive"}
    assert {s.phase for s in steps if s.epoch >= 9} == {"alternate"}
    assert [s.index for s in steps] == list(range(len(steps)))
    lower = [s.lower_epoch for s in steps if s.kind in ("pretrain_lower", "train_lower")]
    assert lower == list(range(len(lower)))


def test_u6_paper_schedule():
    steps = list(its_schedule(paper_its_config(6, epochs=13)))
    tokens = _compact(steps)

    def intensive_block(e: int) -> list[str]:
        uppers = [f"U{e - 5 + i}" for i in range(6)]
        return uppers + [f"G{e}"] + [f"L{e}.{k}" for k in range(6)] + [f"R{e}"]

    assert tokens == ["P"] * 5 + ["R0"] + intensive_block(6) + intensive_block(12) + [
        "U13",
        "G13",
        "L13.0",
        "R13",
    ]
    # 100 epochs: 2 intensive blocks of 6 lower epochs, then 88 alternate ones.
    full = list(its_schedule(paper_its_config(6)))
    assert sum(s.kind == "train_upper" for s in full) == 100
    assert sum(s.kind == "train_lower" for s in full) == 12 + 88
    assert sum(s.kind == "pretrain_lower" for s in full) == 5


@pytest.mark.parametrize(
    ("variant", "expected"),
    [
        ("no-pretrain", ["U1", "U2", "G2", "L2.0", "L2.1", "R2", "U3", "G3", "L3.0", "R3"]),
        (
            "no-intensive",
            [
                "P",
                "R0",
                "U1",
                "G1",
                "L1.0",
                "R1",
                "U2",
                "G2",
                "L2.0",
                "R2",
                "U3",
                "G3",
                "L3.0",
                "R3",
            ],
        ),
        (
            "no-pretrain-no-intensive",
            ["U1", "G1", "L1.0", "R1", "U2", "G2", "L2.0", "R2", "U3", "G3", "L3.0", "R3"],
        ),
        ("independent", ["P", "R0", "U1", "U2", "U3"]),
        ("lower-only", ["P", "R0", "G1", "L1.0", "R1", "G2", "L2.0", "R2", "G3", "L3.0", "R3"]),
    ],
)
def test_ablations(variant, expected):
    cfg = ITSConfig(
        pretrain_epochs=1, epochs=3, intensive_epochs=2, continuous_epochs=2, variant=variant
    )
    assert _compact(list(its_schedule(cfg))) == expected


def test_lower_only_numbers_its_lower_epochs_after_the_pretraining():
    cfg = ITSConfig(pretrain_epochs=2, epochs=3, variant="lower-only")
    steps = list(its_schedule(cfg))
    assert [s.lower_epoch for s in steps if s.kind in ("pretrain_lower", "train_lower")] == [
        0,
        1,
        2,
        3,
        4,
    ]
    assert {s.phase for s in steps if s.epoch > 0} == {"lower-only"}
    assert [s.index for s in steps] == list(range(len(steps)))


#: Every field of every step for E_p = 1, E = 4, E_t = 2, E_c = 2, written out by hand:
#: (kind, phase, epoch, lower_epoch, slice_index, n_slices); ``index`` is the position.
SMALL = ITSConfig(pretrain_epochs=1, epochs=4, intensive_epochs=2, continuous_epochs=2)
SMALL_STEPS = [
    ("pretrain_lower", "pretrain", 0, 0, 0, 1),
    ("refresh_baseline", "pretrain", 0, -1, 0, 1),
    ("train_upper", "intensive", 1, -1, 0, 1),  # 1 % E_c != 0: no lower phase
    ("train_upper", "intensive", 2, -1, 0, 1),
    ("generate_lower_data", "intensive", 2, -1, 0, 1),
    ("train_lower", "intensive", 2, 1, 0, 2),
    ("train_lower", "intensive", 2, 2, 1, 2),
    ("refresh_baseline", "intensive", 2, -1, 0, 1),
    ("train_upper", "alternate", 3, -1, 0, 1),
    ("generate_lower_data", "alternate", 3, -1, 0, 1),
    ("train_lower", "alternate", 3, 3, 0, 1),
    ("refresh_baseline", "alternate", 3, -1, 0, 1),
    ("train_upper", "alternate", 4, -1, 0, 1),
    ("generate_lower_data", "alternate", 4, -1, 0, 1),
    ("train_lower", "alternate", 4, 4, 0, 1),
    ("refresh_baseline", "alternate", 4, -1, 0, 1),
]


def test_schedule_is_a_pure_function():
    expected = [Step(i, *fields) for i, fields in enumerate(SMALL_STEPS)]  # type: ignore[arg-type]
    assert list(its_schedule(SMALL)) == expected
    list(its_schedule(paper_its_config(6, epochs=20)))  # another schedule in between
    assert list(its_schedule(SMALL)) == expected  # no state carried from call to call


def test_bad_its_config():
    with pytest.raises(ValueError, match="continuous_epochs"):
        ITSConfig(continuous_epochs=0)
    with pytest.raises(ValueError, match="variant"):
        ITSConfig(variant="bogus")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="4 and 6"):
        paper_its_config(5)
