"""Jobs of ``egopose humanoid``, ``mocap``, ``data``, ``video`` and ``features compute``."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Sequence

from egopose.errors import InputError
from egopose.pipelines.common import Echo, open_dataset, stderr


# ---- humanoid, mocap, data -----------------------------------------------------------------------------
def build_humanoid(bvh: str | Path, out: str | Path, mapping: str | Path | None = None, echo: Echo = print):
    """``egopose humanoid build``: an MJCF humanoid from a skeleton, checked by MuJoCo before it is written."""
    from egopose.humanoid.builder import build_mjcf
    from egopose.humanoid.model import Humanoid
    from egopose.io import atomic_path
    from egopose.mocap.load import load_motions

    motion, roles = load_motions(bvh, mapping)[0]
    xml = build_mjcf(motion, roles, model_name=Path(out).stem, source_note=f"source skeleton: {bvh}")
    with atomic_path(out) as tmp:  # build_mjcf compiled it: MuJoCo loads what is published
        tmp.write_text(xml)
    h = Humanoid.load(out)
    echo(h.info())
    echo(f"\nwrote {out}")
    return h


def humanoid_info(model: str | Path | None = None, echo: Echo = print) -> str:
    """``egopose humanoid info``: bodies, roles, DoFs, gains, torque limits and masses of a humanoid."""
    from egopose.humanoid.model import Humanoid

    text = Humanoid.load(model).info()
    echo(text)
    return text


def import_mocap(files: Sequence[str | Path], out: str | Path, humanoid: str | Path | None = None,
                 mapping: str | Path | None = None, echo: Echo = print):
    """``egopose mocap import``: retarget mocap files into a dataset folder (no stitching)."""
    from egopose.data.build import build_dataset
    from egopose.humanoid.model import Humanoid

    h = Humanoid.load(humanoid)
    ds = build_dataset(out, [Path(f) for f in files], humanoid=h, mapping=mapping, stitch_clips=False,
                       source_label="egopose mocap import")
    echo(ds.summary())
    echo(f"\nwrote {ds.path}")
    return ds


def render_mocap_take(take: str, out: str | Path, data: str | Path | None = None, frames: int | None = None,
                      size: tuple[int, int] = (480, 360), mapping: str | Path | None = None) -> dict:
    """Render ``take`` (a take of the dataset ``data`` or a mocap file) beside its source skeleton:
    ``OUT.mp4`` and ``OUT.png``. Returns :func:`~egopose.viz.mocap_show.render_beside_source`'s record."""
    from egopose.humanoid.model import Humanoid
    from egopose.viz.mocap_show import render_beside_source

    out = Path(out)
    h = Humanoid.load()
    p = Path(take)
    if p.suffix.lower() in (".bvh", ".amc", ".bin") or p.exists():
        from egopose.humanoid.retarget import retarget
        from egopose.mocap.load import load_motions

        motion, roles = load_motions(p, mapping)[0]
        ref = retarget(motion, roles, h)
        qpos, src, title = ref.qpos, ref.source_pos, p.name
    else:
        ds = open_dataset(data)
        if take not in ds.take_names:
            raise InputError(ds.path, f"no take {take!r}; takes: {', '.join(ds.take_names)}")
        t = ds.take(take)
        qpos, src, title = t.qpos, t.source_pos, take
    if frames:
        qpos, src = qpos[:frames], (None if src is None else src[:frames])
    w, hh = size
    return render_beside_source(h, qpos, source_pos=src, out_mp4=out.with_suffix(".mp4"),
                                out_png=out.with_suffix(".png"), width=w, height=hh, title=title)


def show_mocap(take: str, out: str | Path, data=None, frames: int | None = None, size=(480, 360), mapping=None,
               echo: Echo = print) -> dict:
    """``egopose mocap show``: :func:`render_mocap_take` and where it wrote."""
    res = render_mocap_take(take, out, data, frames, size, mapping)
    echo(f"wrote {res['mp4']} and {res['png']} ({res['frames']} frames)")
    return res


def build_data(bvh: str | Path | None = None, out: str | Path | None = None, stitch: bool = False,
               mapping: str | Path | None = None, echo: Echo = print):
    """``egopose data build``: the embedded dataset, or one from a folder of mocap files (``bvh``)."""
    from egopose.data.build import build_dataset, build_embedded, default_dataset_dir, mocap_files_in

    if bvh:
        if not out:
            raise InputError(None, "--out is required with --bvh")
        ds = build_dataset(out, mocap_files_in(bvh), mapping=mapping, stitch_clips=stitch,
                           source_label=f"egopose data build --bvh {bvh}")
    else:
        ds = build_embedded(out or default_dataset_dir())
    echo(ds.summary())
    echo(f"\nwrote {ds.path}")
    return ds


def data_info(path: str | Path | None = None, echo: Echo = print) -> str:
    """``egopose data info``: a dataset's subjects, takes and splits."""
    text = open_dataset(path).summary()
    echo(text)
    return text


# ---- video and features --------------------------------------------------------------------------------
def render_video(dataset: str | Path | None = None, family: str = "both", seed: int = 0,
                 size: tuple[int, int] = (128, 128), side_size: tuple[int, int] = (160, 120),
                 takes: Sequence[str] | None = None, out: str | Path | None = None, echo: Echo = print) -> list[Path]:
    """``egopose video render``: egocentric frames, side view and keypoints of every take (or ``takes``)."""
    import json

    from egopose.video.render import RenderConfig, render_dataset

    ds = open_dataset(dataset)
    cfg = RenderConfig(ego_size=tuple(size), side_size=tuple(side_size))
    families = ["lab", "wild"] if family == "both" else [family]
    t0 = time.time()
    written = []
    for fam in families:
        outs = render_dataset(ds.path, fam, seed=seed, takes=takes, config=cfg, out_root=out)
        for o in outs:
            m = json.loads((o / "meta.json").read_text())
            ms = m["ms_per_frame"]
            echo(f"wrote {o} ({m['num_frames']} frames; ego {ms['ego']:.1f} ms/frame, side {ms['side']:.1f} ms/frame)")
        written += outs
    echo(f"rendered in {time.time() - t0:.1f} s")
    return written


def import_videos(videos: Sequence[str | Path], out: str | Path, size: tuple[int, int] = (128, 128),
                  fps: float | None = None, echo: Echo = print) -> list[Path]:
    """``egopose video import``: real head-camera videos as take folders (30 fps)."""
    import json

    from egopose.video.io import import_videos as _import

    outs = _import(videos, out, size=tuple(size), input_fps=fps)
    for src, o in zip(videos, outs):
        m = json.loads((o / "meta.json").read_text())
        echo(f"wrote {o} ({m['num_frames']} frames at 30 fps from {m['source_frames']} at {m['source_fps']:g} fps "
             f"of {src})")
    return outs


def show_video(take: str, out: str | Path, data: str | Path | None = None, frames: int = 6, seed: int = 0,
               echo: Echo = print, note: Echo = stderr) -> Path:
    """``egopose video show``: a contact sheet of a take's lab and wild video (rendered first if missing),
    or of one rendered or imported take folder."""
    from egopose.video.render import render_dataset
    from egopose.viz.contact_sheet import contact_sheet

    p = Path(take)
    if p.is_dir() and (p / "meta.json").exists():
        sheet = contact_sheet(p, None, out, frames=frames)
    else:
        ds = open_dataset(data)
        if take not in ds.take_names:
            raise InputError(ds.path, f"no take {take!r}; takes: {', '.join(ds.take_names)}")
        dirs = []
        for fam in ("lab", "wild"):
            d = ds.video_dir(fam, take)
            if not (d / "meta.json").exists():
                note(f"rendering {take} ({fam}) first ...")
                render_dataset(ds.path, fam, seed=seed, takes=[take])
            dirs.append(d)
        sheet = contact_sheet(dirs[0], dirs[1], out, frames=frames)
    echo(f"wrote {sheet}")
    return sheet


def compute_features(dataset: str | Path, family: str | None = None, encoder: str | Path | None = None,
                     echo: Echo = print) -> dict:
    """``egopose features compute``: flow and ψ of every rendered take, cached beside its frames."""
    from egopose.data.dataset import video_root
    from egopose.features.cache import default_encoder_dir, features_for_dataset

    enc = encoder or default_encoder_dir(dataset)
    out = features_for_dataset(dataset, enc, family, progress=True)
    echo(f"wrote psi for {len(out)} take videos with encoder {enc}: "
         f"{video_root(dataset)}/<family>/<take>/{next(iter(out.values())).name}")
    return out
