

def test_shuffled_takes_and_prefix_within(embedded_dataset):
    """The curve scripts' seeded order: originals of one part, without the left-out people, permuted by the
    generator; budgets are the longest prefix within a frame count."""
    import numpy as np

    from egopose.data.protocols import prefix_within, shuffled_takes

    ds = embedded_dataset
    a = shuffled_takes(ds, "train", {"16"}, np.random.default_rng(0))
    assert a == shuffled_takes(ds, "train", {"16"}, np.random.default_rng(0))
    assert sorted(a) == sorted(n for n in ds.take_names if ds.entry(n)["part"] == "train"
                               and ds.entry(n)["subject"] != "16" and "mirror_of" not in ds.entry(n))
    frames = [ds.entry(n)["num_frames"] for n in a]
    assert prefix_within(ds, a, sum(frames[:2])) == a[:2]
    assert prefix_within(ds, a, sum(frames[:2]) - 1) == a[:1]
    assert prefix_within(ds, a, 0) == []
