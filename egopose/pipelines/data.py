"""Jobs of ``egopose humanoid``, ``mocap``, ``data``, ``video`` and ``features compute``."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Sequence

from egopose.data.dataset import name_list
from egopose.errors import InputError
from egopose.io import check_output_path
from egopose.pipelines.common import Echo, open_dataset, stderr


# ---- humanoid, mocap, data -----------------------------------------------------------------------------
def build_humanoid(bvh: str | Path, out: str | Path, mapping: str | Path | None = None, echo: Echo = print):
    """``egopose humanoid build``: an MJCF humanoid from a skeleton, checked by MuJoCo before it is written."""
    from egopose.humanoid.builder import build_mjcf
    from egopose.humanoid.model import Humanoid
    from egopose.io import write_text
    from egopose.mocap.load import load_motions

    out = check_output_path(out, "file", "--out")
    motion, roles = load_motions(bvh, mapping)[0]
    xml = build_mjcf(motion, roles, model_name=out.stem, source_note=f"source skeleton: {bvh}")
    Humanoid.from_xml_string(xml, out)  # refuse to publish a model MuJoCo cannot load (named as the output)
    write_text(out, xml)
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
                 mapping: str | Path | None = None, progress: bool = True, echo: Echo = print):
    """``egopose mocap import``: retarget mocap files into a dataset folder (no stitching)."""
    from egopose.data.build import build_dataset
    from egopose.humanoid.model import Humanoid

    check_output_path(out, "dir", "--out")
    h = Humanoid.load(humanoid)
    ds = build_dataset(out, [Path(f) for f in files], humanoid=h, mapping=mapping, stitch_clips=False, strict=True,
                       source_label="egopose mocap import", progress=progress)
    echo(ds.summary())
    echo(f"\nwrote {ds.path}")
    return ds


def render_mocap_take(take: str, out: str | Path, data: str | Path | None = None, frames: int | None = None,
                      size: tuple[int, int] = (480, 360), mapping: str | Path | None = None,
                      progress: bool = True) -> dict:
    """Render ``take`` (a take of the dataset ``data`` or a mocap file) beside its source skeleton:
    ``OUT.mp4`` and ``OUT.png``. Returns :func:`~egopose.viz.mocap_show.render_beside_source`'s record.
    ``progress``: a bar for long takes (off: never)."""
    from egopose.humanoid.model import Humanoid
    from egopose.viz.mocap_show import render_beside_source

    out = Path(out)
    for f in (out.with_suffix(".mp4"), out.with_suffix(".png")):
        check_output_path(f, "file", "--out")
    h = Humanoid.load()
    p = Path(take)
    if p.suffix.lower() in (".bvh", ".amc", ".bin") or p.exists():
        from egopose.humanoid.retarget import retarget
        from egopose.mocap.load import load_motions

        motion, roles = load_motions(p, mapping)[0]
        ref = retarget(motion, roles, h)
        qpos, src, title = ref.qpos, ref.source_pos, p.name
    else:
        ds = open_dataset(data, progress=progress)
        if take not in ds.take_names:
            raise InputError(ds.path, f"no take {take!r}; takes: {name_list(ds.take_names)}")
        t = ds.take(take)
        qpos, src, title = t.qpos, t.source_pos, take
    if frames:
        qpos, src = qpos[:frames], (None if src is None else src[:frames])
    w, hh = size
    return render_beside_source(h, qpos, source_pos=src, out_mp4=out.with_suffix(".mp4"),
                                out_png=out.with_suffix(".png"), width=w, height=hh, title=title,
                                progress=None if progress else False)


def show_mocap(take: str, out: str | Path, data=None, frames: int | None = None, size=(480, 360), mapping=None,
               progress: bool = True, echo: Echo = print) -> dict:
    """``egopose mocap show``: :func:`render_mocap_take` and where it wrote."""
    res = render_mocap_take(take, out, data, frames, size, mapping, progress)
    echo(f"wrote {res['mp4']} and {res['png']} ({res['frames']} frames)")
    return res


def build_data(bvh: Sequence[str | Path] | str | Path | None = None, out: str | Path | None = None,
               stitch: bool = False, mapping: Sequence[str | Path] | str | Path | None = None, progress: bool = True,
               mirror: bool = False, workers: int = 1, strict: bool = False, cache: bool = True,
               level_feet: bool = False, echo: Echo = print):
    """``egopose data build``: the embedded dataset, or one from folders of mocap files (``bvh``): parallel
    retargeting, a per-clip cache (a killed build resumes), per-file failures in one summary table.
    ``level_feet``: stance soles levelled per clip (:func:`egopose.humanoid.retarget.level_stance_feet`)."""
    from egopose.data.build import BuildConfig, build_dataset, build_embedded, default_dataset_dir, mocap_files_in

    cfg = BuildConfig(level_feet=level_feet)
    if bvh and not out:
        raise InputError(None, "--out is required with --bvh")
    if out:
        check_output_path(out, "dir", "--out")
    if bvh:
        if not out:
            raise InputError(None, "--out is required with --bvh")
        roots = [Path(b) for b in ([bvh] if isinstance(bvh, (str, Path)) else bvh)]
        maps = None if mapping is None else ([mapping] if isinstance(mapping, (str, Path)) else list(mapping))
        report: list = []
        ds = build_dataset(out, mocap_files_in(*roots), mapping=maps, stitch_clips=stitch, roots=roots,
                           workers=workers, cache=cache, strict=strict, mirror=mirror, report=report, cfg=cfg,
                           source_label="egopose data build --bvh " + " ".join(map(str, roots)), progress=progress)
        echo(report[0].table + "\n")
    else:
        if level_feet and not out:
            raise InputError(None, "--level-feet builds the embedded clips into another folder: give --out "
                             "(the default folder holds the dataset the shipped models were trained on)")
        ds = build_embedded(out or default_dataset_dir(), progress=progress, cfg=cfg)
    echo(ds.summary())
    echo(f"\nwrote {ds.path}")
    return ds


def data_info(path: str | Path | None = None, progress: bool = True, echo: Echo = print) -> str:
    """``egopose data info``: a dataset's subjects, takes and splits."""
    text = open_dataset(path, progress=progress).summary()
    echo(text)
    return text


# ---- video and features --------------------------------------------------------------------------------
def render_video(dataset: str | Path | None = None, family: str = "both", seed: int = 0,
                 size: tuple[int, int] = (128, 128), side_size: tuple[int, int] = (160, 120),
                 takes: Sequence[str] | None = None, out: str | Path | None = None, progress: bool = True,
                 parts: Sequence[str] = (), mirrored: bool = False, ego_only: bool = False, workers: int = 1,
                 resume: bool = False, scenes: int = 1, echo: Echo = print) -> list[Path]:
    """``egopose video render``: egocentric frames, side view and keypoints of every take (or ``takes``;
    or the takes of split ``parts``, mirrored ones only with ``mirrored``). ``ego_only``: no side view and
    no mp4s. ``workers`` processes; ``resume`` skips takes already rendered with the same seed. ``scenes``:
    each take in that many seeded scenes per family, the first exactly the single-scene render
    (``<family>/``), the others in ``<family>-1/``, ``<family>-2/``, ... (training variety; the protocols
    score the first)."""
    import dataclasses
    import json

    from egopose.data.dataset import check_scenes
    from egopose.video.render import RenderConfig, render_dataset

    check_scenes(scenes)
    if out is not None:
        check_output_path(out, "dir", "--out")
    ds = open_dataset(dataset, progress=progress)
    cfg = RenderConfig(ego_size=tuple(size), side_size=tuple(side_size))
    if ego_only:
        cfg = dataclasses.replace(cfg, side=False, mp4=False)
    if parts:
        pool = (takes or ds.take_names) if mirrored else ds.originals(names=takes or ds.take_names)
        takes = [n for n in pool if ds.entry(n).get("part") in parts]
    families = ["lab", "wild"] if family == "both" else [family]
    t0 = time.time()
    written = []
    for fam, k in ((f, k) for f in families for k in range(scenes)):
        outs = render_dataset(ds.path, fam, seed=seed, takes=takes, config=cfg, out_root=out, progress=progress,
                              workers=workers, resume=resume, scene=k)
        for o in outs if len(outs) <= 20 else []:
            m = json.loads((o / "meta.json").read_text())
            ms = m["ms_per_frame"]
            side = f", side {ms['side']:.1f} ms/frame" if ms["side"] is not None else ""
            echo(f"wrote {o} ({m['num_frames']} frames; ego {ms['ego']:.1f} ms/frame{side})")
        if len(outs) > 20:
            echo(f"wrote {len(outs)} takes under {outs[0].parent}")
        written += outs
    echo(f"rendered in {time.time() - t0:.1f} s")
    return written


def import_videos(videos: Sequence[str | Path], out: str | Path, size: tuple[int, int] = (128, 128),
                  fps: float | None = None, progress: bool = True, echo: Echo = print) -> list[Path]:
    """``egopose video import``: real head-camera videos as take folders (30 fps)."""
    import json

    from egopose.video.io import import_videos as _import

    check_output_path(out, "dir", "--out")
    outs = _import(videos, out, size=tuple(size), input_fps=fps, progress=progress)
    for src, o in zip(videos, outs):
        m = json.loads((o / "meta.json").read_text())
        echo(f"wrote {o} ({m['num_frames']} frames at 30 fps from {m['source_frames']} at {m['source_fps']:g} fps "
             f"of {src})")
    return outs


def show_video(take: str, out: str | Path, data: str | Path | None = None, frames: int = 6, seed: int = 0,
               progress: bool = True, echo: Echo = print, note: Echo = stderr) -> Path:
    """``egopose video show``: a contact sheet of a take's lab and wild video (rendered first if missing),
    or of one rendered or imported take folder."""
    from egopose.video.render import render_dataset
    from egopose.viz.contact_sheet import contact_sheet

    check_output_path(out, "file", "--out")
    p = Path(take)
    if p.is_dir() and (p / "meta.json").exists():
        sheet = contact_sheet(p, None, out, frames=frames)
    else:
        ds = open_dataset(data, progress=progress)
        if take not in ds.take_names:
            raise InputError(ds.path, f"no take {take!r}; takes: {name_list(ds.take_names)}")
        dirs = []
        for fam in ("lab", "wild"):
            d = ds.video_dir(fam, take)
            if not (d / "meta.json").exists():
                note(f"rendering {take} ({fam}) first ...")
                render_dataset(ds.path, fam, seed=seed, takes=[take], progress=progress)
            dirs.append(d)
        sheet = contact_sheet(dirs[0], dirs[1], out, frames=frames)
    echo(f"wrote {sheet}")
    return sheet


def compute_features(dataset: str | Path, family: str | None = None, encoder: str | Path | None = None,
                     progress: bool = True, scenes: int = 1, flow_only: bool = False, echo: Echo = print,
                     workers: int = 1) -> dict:
    """``egopose features compute``: flow and ψ of every rendered take (``scenes``: and of its extra scenes),
    cached beside its frames; ``flow_only``: the flow only (no encoder needed); ``workers``: processes."""
    from egopose.data.dataset import video_root
    from egopose.features.cache import default_encoder_dir, features_for_dataset

    if flow_only:
        out = features_for_dataset(dataset, encoder, family, progress=progress, scenes=scenes, flow_only=True,
                                   workers=workers)
        echo(f"wrote optical flow for {len(out)} take videos: "
             f"{video_root(dataset)}/<family>/<take>/{next(iter(out.values())).name}")
        return out
    enc = encoder or default_encoder_dir(dataset)
    out = features_for_dataset(dataset, enc, family, progress=progress, scenes=scenes, workers=workers)
    echo(f"wrote psi for {len(out)} take videos with encoder {enc}: "
         f"{video_root(dataset)}/<family>/<take>/{next(iter(out.values())).name}")
    return out
