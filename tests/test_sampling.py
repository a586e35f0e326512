"""Which takes episodes start in: ∝ frames by default, evened out over people with ``--balance-people``."""

from __future__ import annotations

import numpy as np
import pytest

from egopose.data.protocols import person_balance_weights
from egopose.sim.env import EnvConfig, ImitationBatch, take_probabilities
from egopose.sim.reference import load_references


def test_take_probabilities_by_hand():
    np.testing.assert_allclose(take_probabilities(np.array([100, 300])), [0.25, 0.75])
    np.testing.assert_allclose(take_probabilities(np.array([100, 300]), np.array([3.0, 1.0])), [0.5, 0.5])
    np.testing.assert_allclose(take_probabilities(np.array([100, 300]), np.array([0.0, 2.0])), [0.0, 1.0])
    for bad in ([1.0], [-1.0, 1.0], [np.nan, 1.0], [0.0, 0.0]):
        with pytest.raises(ValueError, match="take weights"):
            take_probabilities(np.array([100, 300]), np.array(bad))


class _Manifest:
    """The two fields person_balance_weights reads of a dataset's takes."""

    def __init__(self, takes: dict[str, tuple[str, int]]):
        self.takes = takes

    def entry(self, name: str) -> dict:
        subject, frames = self.takes[name]
        return {"subject": subject, "num_frames": frames}


def _person_shares(ds, names, alpha):
    p = take_probabilities(np.array([ds.entry(n)["num_frames"] for n in names]), np.array(
        person_balance_weights(ds, names, alpha)))
    shares: dict[str, float] = {}
    for n, x in zip(names, p):
        shares[ds.entry(n)["subject"]] = shares.get(ds.entry(n)["subject"], 0.0) + float(x)
    return shares


def test_person_balance_shares_by_hand():
    # a large pool (900 frames in three takes) and two small people (100 frames each)
    ds = _Manifest({"a1": ("pool", 300), "a2": ("pool", 500), "a3": ("pool", 100), "b1": ("b", 40), "b2": ("b", 60),
                    "c1": ("c", 100)})
    names = list(ds.takes)
    assert person_balance_weights(ds, names, 0.0) == (1.0,) * 6
    assert _person_shares(ds, names, 0.0) == pytest.approx({"pool": 9 / 11, "b": 1 / 11, "c": 1 / 11})
    assert _person_shares(ds, names, 1.0) == pytest.approx({"pool": 1 / 3, "b": 1 / 3, "c": 1 / 3})
    # alpha 0.5: shares ∝ sqrt(frames) = 30 : 10 : 10
    assert _person_shares(ds, names, 0.5) == pytest.approx({"pool": 0.6, "b": 0.2, "c": 0.2})
    # within a person, takes keep their frame proportions
    p = take_probabilities(np.array([300, 500, 100, 40, 60, 100]), np.array(person_balance_weights(ds, names, 1.0)))
    assert p[1] / p[0] == pytest.approx(5 / 3) and p[4] / p[3] == pytest.approx(1.5)
    # only the listed takes count: a person's held-out takes do not shrink its factor
    assert person_balance_weights(ds, ["a1", "c1"], 1.0) == pytest.approx((1 / 300, 1 / 100))
    with pytest.raises(ValueError):
        person_balance_weights(ds, names, 1.5)


def test_env_starts_follow_the_weights(embedded_dataset, humanoid):
    names = embedded_dataset.take_names[:3]
    refs = load_references(embedded_dataset, names, humanoid)
    cfg = EnvConfig(horizon=5)
    env = ImitationBatch(humanoid, refs, 1, cfg, seed=3, take_weights=np.array([0.0, 1.0, 1.0]))
    counts = np.zeros(3, int)
    for _ in range(300):
        env.reset_env(0)
        counts[env.take[0]] += 1
    assert counts[0] == 0  # a take of weight 0 never starts an episode
    lengths = np.array([r.num_frames for r in refs], float)
    expect = lengths[1] / (lengths[1] + lengths[2])
    assert abs(counts[1] / 300 - expect) < 0.1  # the others ∝ frames (binomial sd < 0.03)
    # no weights: the same seed draws the same takes as weights of all ones
    a = ImitationBatch(humanoid, refs, 1, cfg, seed=5)
    b = ImitationBatch(humanoid, refs, 1, cfg, seed=5, take_weights=np.ones(3))
    for _ in range(20):
        a.reset_env(0)
        b.reset_env(0)
        assert (a.take[0], a.start[0]) == (b.take[0], b.start[0])


def test_held_out_references_whole_people_or_one_part(embedded_dataset, humanoid):
    from egopose.rl.tracking import held_out_references

    spec = [(str(embedded_dataset.path), "47")]
    split = embedded_dataset.split("single-subject", "47")
    whole = held_out_references(spec, humanoid)
    test = held_out_references(spec, humanoid, part="test")
    train = held_out_references(spec, humanoid, part="train")
    assert sorted(r.name for r in whole) == sorted(split["train"] + split["test"])
    assert [r.name for r in test] == split["test"] and [r.name for r in train] == split["train"]
    with pytest.raises(ValueError):
        held_out_references(spec, humanoid, part="val")
    with pytest.raises(KeyError):
        held_out_references([(str(embedded_dataset.path), "999")], humanoid)


def test_results_per_person_combine_to_the_joint_evaluation(embedded_dataset, humanoid):
    from egopose.rl.tracking import TRACKING_ENV, combine_results, evaluate

    names = [n for n in embedded_dataset.take_names if embedded_dataset.entry(n)["subject"] in ("47", "77")]
    refs = load_references(embedded_dataset, names, humanoid)
    zero = lambda o: np.zeros((len(o), humanoid.num_hinges))  # noqa: E731
    a = [r for r in refs if embedded_dataset.entry(r.name)["subject"] == "47"]
    b = [r for r in refs if embedded_dataset.entry(r.name)["subject"] == "77"]
    joint = evaluate(humanoid, a + b, zero, TRACKING_ENV, episodes_per_take=2)
    parts = [evaluate(humanoid, x, zero, TRACKING_ENV, episodes_per_take=2) for x in (a, b)]
    got = combine_results(parts)
    assert got["steps"] == joint["steps"] and got["episodes"] == joint["episodes"]
    for k in ("reward", "E_pose_hinges", "episode_len", "falls_per_min", "force_bw"):
        assert got[k] == pytest.approx(joint[k], rel=1e-12, abs=1e-12), k


def test_evaluation_hands_out_the_hinge_errors_it_scores(embedded_dataset, humanoid):
    """``evaluate(errors=...)``: one hinge error vector per scored step for each frame offset; offset 0's norms
    average to the E_pose it returns, and the paper's PD law (no learning) trails its reference: nearer the frame
    before the scored one than the one after."""
    from egopose.rl.tracking import TRACKING_ENV, evaluate

    refs = load_references(embedded_dataset, embedded_dataset.take_names[:2], humanoid)
    errors = {-1: [], 0: [], 1: []}
    r = evaluate(humanoid, refs, lambda o: np.zeros((len(o), humanoid.num_hinges)), TRACKING_ENV,
                 episodes_per_take=2, errors=errors)
    assert all(len(v) == r["steps"] and v[0].shape == (humanoid.num_hinges,) for v in errors.values())
    norms = {d: np.linalg.norm(np.asarray(v), axis=1).mean() for d, v in errors.items()}
    assert norms[0] == pytest.approx(r["E_pose_hinges"], rel=1e-12)
    assert norms[-1] < norms[0] < norms[1], norms
