"""Dataset statistics as LeRobot carries them: exact against numpy, aggregation as LeRobot aggregates."""

from __future__ import annotations

import numpy as np

from tapvla_convert.export import stats as fs


def test_image_stats_equal_numpy_over_the_sampled_downsampled_pixels() -> None:
    rng = np.random.default_rng(0)
    imgs = [rng.integers(0, 256, (480, 640, 3), dtype=np.uint8) for _ in range(12)]
    imgs.append(np.full((480, 640, 3), 7, np.uint8))
    got = fs.image_stats(imgs)
    flat = np.stack([fs.downsample(i) for i in imgs]).astype(np.float64).reshape(-1, 3) / 255.0
    want = {"min": flat.min(0), "max": flat.max(0), "mean": flat.mean(0), "std": flat.std(0)}
    want |= {k: np.quantile(flat, q, axis=0) for k, q in fs.QUANTILES.items()}
    for k, v in want.items():
        assert got[k].shape == (3, 1, 1)
        assert np.allclose(got[k].ravel(), v, rtol=0, atol=1e-12), k
    assert got["count"].tolist() == [13]


def test_sampling_and_downsampling_follow_lerobot() -> None:
    assert fs.sample_indices(50) == list(range(50))  # fewer than 100 frames: all of them
    idx = fs.sample_indices(10_000)
    assert len(idx) == 1000 and idx[0] == 0 and idx[-1] == 9999  # n ** 0.75
    assert fs.downsample(np.zeros((480, 640, 3), np.uint8)).shape == (120, 160, 3)  # stride int(640 / 150) = 4
    assert fs.downsample(np.zeros((240, 299, 3), np.uint8)).shape == (240, 299, 3)


def test_aggregate_is_the_stats_of_the_union() -> None:
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(40, 3)), rng.normal(2.0, 3.0, size=(60, 3))
    agg = fs.aggregate([fs.vector_stats(a), fs.vector_stats(b)])
    both = np.concatenate([a, b])
    assert np.allclose(agg["mean"], both.mean(0)) and np.allclose(agg["std"], both.std(0))
    assert np.allclose(agg["min"], both.min(0)) and np.allclose(agg["max"], both.max(0))
    assert agg["count"].tolist() == [100]


def test_image_stats_of_images_given_one_at_a_time_are_those_of_the_list() -> None:
    # The export keeps only the histograms of its sample (memory flat in the episode's length).
    rng = np.random.default_rng(1)
    imgs = [rng.integers(0, 256, (240, 320, 3), dtype=np.uint8) for _ in range(5)] + \
        [rng.integers(0, 256, (480, 640, 3), dtype=np.uint8) for _ in range(3)]
    acc = fs.ImageStats()
    for img in imgs:
        acc.add(img)
    got, want = acc.result(), fs.image_stats(imgs)
    assert got.keys() == want.keys()
    for k in want:
        assert np.array_equal(got[k], want[k]), k
