"""Which takes train the estimation model and which takes each evaluation protocol scores (paper Sec. 4).

One model (flow encoder, state regressor F, estimation policy) is trained per dataset with one subject
held out entirely (``held_out``). It learns from the *first 80 %* of every other subject (the single-subject
train takes) rendered in lab scenes. Then:

* ``single-subject``: the last 20 % of the training subjects (frames no component saw), lab video;
* ``cross-subject``: every take of the held-out subject, lab video (a subject no component saw);
* ``wild``: the same test takes as both protocols above, rendered in the held-out outdoor "wild" family
  (other scenes, camera noise, motion blur, mounting wobble) — the in-the-wild stand-in, since no
  registry ships real egocentric video with ground truth.

More visual variety per motion: a training take may be rendered in several seeded lab scenes
(``egopose video render --scenes N``: scene 0 in ``lab``, the others in ``lab-1``, ``lab-2``, ...).
:func:`video_pool` is where training picks them up — every scene of a training take, only scene 0 of a
test (validation) take — and every protocol above scores scene 0 only, so its numbers stay comparable.
"""

from __future__ import annotations

from dataclasses import dataclass

from pathlib import Path
from typing import Sequence

import numpy as np

from egopose.errors import InputError

PROTOCOLS = ("single-subject", "cross-subject", "wild")
#: default held-out subject of the embedded dataset: its 1,045 frames (35 s) make the largest test set
#: that still leaves the largest subject (69) for training
DEFAULT_HELD_OUT = "16"


@dataclass(frozen=True)
class EvalSet:
    protocol: str
    family: str            # video family: "lab" or "wild"
    takes: tuple[str, ...]


def person_balance_weights(dataset, takes: Sequence[str], alpha: float) -> tuple[float, ...]:
    """Per-take sampling factors that even out people: take k of person p gets ``F_p ** -alpha``, where F_p is
    the frames of p's takes in ``takes``; with episodes started ∝ frames × factor
    (:func:`egopose.sim.env.take_probabilities`) person p's share of episodes is ∝ ``F_p ** (1 - alpha)``:
    alpha 0 the frames (one large pool dominates), 1 every person the same share."""
    if not 0.0 <= alpha <= 1.0:
        raise ValueError(f"person balance must be in [0, 1], not {alpha!r}")
    frames: dict[str, int] = {}
    for n in takes:
        e = dataset.entry(n)
        frames[e["subject"]] = frames.get(e["subject"], 0) + int(e["num_frames"])
    return tuple(float(frames[dataset.entry(n)["subject"]]) ** -alpha for n in takes)


def held_out_subject(dataset, held_out: str | None = None) -> str:
    subjects = dataset.subjects
    if held_out is None:
        held_out = DEFAULT_HELD_OUT if DEFAULT_HELD_OUT in subjects else subjects[0]
    if held_out not in subjects:
        raise InputError(None, f"no subject {held_out!r} in {dataset.path}; subjects: {', '.join(subjects)}")
    return held_out


def training_takes(dataset, held_out: str | None = None) -> list[str]:
    """The single-subject train takes (first 80 %) of every subject except the held-out one."""
    s0 = held_out_subject(dataset, held_out)
    return [n for s in dataset.subjects if s != s0 for n in dataset.split("single-subject", s)["train"]]


def eval_set(dataset, protocol: str, held_out: str | None = None) -> EvalSet:
    s0 = held_out_subject(dataset, held_out)
    seen = [n for s in dataset.subjects if s != s0 for n in dataset.split("single-subject", s)["test"]]
    unseen = [n for n in dataset.take_names if dataset.entry(n)["subject"] == s0]
    if protocol == "single-subject":
        return EvalSet(protocol, "lab", tuple(seen))
    if protocol == "cross-subject":
        return EvalSet(protocol, "lab", tuple(unseen))
    if protocol == "wild":
        return EvalSet(protocol, "wild", tuple(seen + unseen))
    raise ValueError(f"protocol must be one of {', '.join(PROTOCOLS)}, not {protocol!r}")


def video_pool(dataset, train: Sequence[str], test: Sequence[str] = (), scenes: int = 1,
               family: str = "lab") -> dict[str, list[Path]]:
    """The video folders training reads, per take: the first ``scenes`` scenes of ``family`` of every
    ``train`` take (``[scene 0, scene 1, ...]``), and only scene 0 of every ``test`` take (what validates;
    the protocols score scene 0 too). A take in both lists is an :class:`InputError`. Folders are not
    checked for existence here (the readers name a missing one)."""
    both = sorted(set(train) & set(test))
    if both:
        raise InputError(dataset.path, f"take {both[0]!r} is both a training and a test take")
    out = {n: dataset.scene_dirs(family, n, scenes) for n in train}
    out.update({n: dataset.scene_dirs(family, n, 1) for n in test})
    return out


def shuffled_takes(dataset, part: str, left_out, rng: np.random.Generator) -> list[str]:
    """The original takes (no mirrors) of ``part`` ("train" or "test") whose subject is not in ``left_out``, in
    ``rng``'s permutation: the seeded order F's learning curve and the head-motion oracle draw budgets from."""
    names = [n for n in dataset.originals()
             if dataset.entry(n)["part"] == part and dataset.entry(n)["subject"] not in set(left_out)]
    return [names[i] for i in rng.permutation(len(names))]


def prefix_within(dataset, names: list[str], frames: int) -> list[str]:
    """The longest prefix of ``names`` whose takes hold at most ``frames`` frames together."""
    cum = np.cumsum([dataset.entry(n)["num_frames"] for n in names])
    return names[:int(np.searchsorted(cum, frames, side="right"))]
