"""The seed registry (rvt_ros.core.seeds): three disjoint ranges with one meaning each."""
from rvt_ros.core import seeds


def test_the_ranges_are_disjoint_and_named():
    assert [str(r) for r in seeds.RANGES] == ["train (0-99999)", "validation (100000-199999)", "test (400000-499999)"]
    edges = [(r.start, r.stop) for r in seeds.RANGES]
    assert all(a[1] <= b[0] for a, b in zip(edges, edges[1:]))


def test_a_seed_has_at_most_one_range():
    assert seeds.range_of(0) is seeds.TRAIN and seeds.range_of(99_999) is seeds.TRAIN
    assert seeds.range_of(100_000) is seeds.VALIDATION and seeds.range_of(199_999) is seeds.VALIDATION
    assert seeds.range_of(250_000) is None and seeds.range_of(500_000) is None
    assert seeds.range_of(400_000) is seeds.TEST and 400_123 in seeds.TEST and 399_999 not in seeds.TEST


def test_counts_and_description():
    assert seeds.ranges_of([400_001, 3, 100_000, 100_001, 300_000]) == {"train": 1, "validation": 2, "test": 1, "none": 1}
    assert seeds.describe(range(100_000, 100_005)) == "validation (100000-199999): 5 seeds"
    assert seeds.describe([7, 400_000]) == "train (0-99999): 1 seed; test (400000-499999): 1 seed"
    assert seeds.describe([]) == "no seeds"
