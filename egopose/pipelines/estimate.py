"""Jobs of ``egopose estimate``, ``egopose eval`` and ``egopose demo``: the estimation model on video."""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Sequence

from egopose.errors import InputError
from egopose.io import check_output_path
from egopose.pipelines.common import (Echo, default_model_dir, default_pathpose_dir, default_vgail_dir, ensure_video,
                                      open_dataset, read_frames, stderr)
from egopose.pipelines.data import render_mocap_take

PROTOCOLS = ("single-subject", "cross-subject", "wild")


def estimate_video(video: str | Path, out: str | Path, model: str | Path | None = None, bvh: str | Path | None = None,
                   failsafe: str = "value", kappa: float = 0.6, fps: float | None = None, progress: bool = True,
                   echo: Echo = print, note: Echo = stderr):
    """``egopose estimate``: the wearer's motion from a video file, a take folder or an ``ego.npy``; writes the
    result ``.npz`` (and a BVH). Returns the :class:`~egopose.infer.estimate.Estimate`."""
    from egopose.infer.estimate import EstimationModel, estimate, save_estimate, write_estimate_bvh
    from egopose.io import atomic_path

    check_output_path(out, "file", "--out")
    if bvh:
        check_output_path(bvh, "file", "--bvh")
    t0 = time.time()
    m = EstimationModel.load(model or default_model_dir())
    src = Path(video)
    frames = read_frames(src, fps)
    est = estimate(m, frames, mode=failsafe, kappa=kappa, path=src, progress=progress)
    for w in est.warnings:
        note(f"egopose: warning: {w}")
    with atomic_path(out, suffix=".npz") as tmp:  # the npz and the BVH land together, or neither does
        save_estimate(tmp, est, m.humanoid, source=str(src))
        if bvh:
            with atomic_path(bvh) as tmp_bvh:
                write_estimate_bvh(tmp_bvh, m.humanoid, est.qpos)
    force = "" if est.force_bw is None or not len(est.force_bw) else \
        f", residual root force {float(est.force_bw.mean()):.3f} body weights on average (not in the paper)"
    msg = f"wrote {out} ({len(est.qpos)} frames, {est.num_resets} fail-safe resets{force}, {time.time() - t0:.1f} s)"
    echo(msg + (f" and {bvh}" if bvh else ""))
    return est


def pathpose_for(model, pathpose: str | Path | None, methods: Sequence[str], explicit: bool,
                 note: Echo = stderr) -> tuple[tuple[str, ...], object]:
    """The PathPose bank for estimation model ``model`` when ``methods`` name PathPose: ``pathpose`` (default: the
    shipped one). A bank built on another encoder's ψ is an :class:`InputError` when PathPose was asked for
    (``explicit`` or ``pathpose`` given); otherwise the row is left out with a note. -> (methods, bank or None)"""
    from egopose.models.pathpose import check_encoder, load_pathpose

    methods = tuple(methods)
    if "PathPose" not in methods:
        return methods, None
    where = Path(pathpose) if pathpose else default_pathpose_dir()
    bank = load_pathpose(where)
    try:
        check_encoder(bank, model.encoder.weights_sha256, where)
    except InputError:
        if explicit or pathpose:
            raise
        note(f"egopose: PathPose left out: the shipped bank reads another encoder's ψ than {model.path}; build one "
             "with 'egopose train pathpose --encoder <the model>/encoder' and pass it with --pathpose")
        return tuple(n for n in methods if n != "PathPose"), None
    return methods, bank


def vgail_for(model, vgail: str | Path | None, methods: Sequence[str], explicit: bool,
              note: Echo = stderr) -> tuple[tuple[str, ...], object]:
    """VGAIL's estimation model when ``methods`` name VGAIL: ``vgail`` (default: the shipped one). It must share
    the estimation model's held-out subject; with the shipped one and another model's held-out subject the row is
    left out with a note unless VGAIL was asked for (``explicit`` or ``vgail`` given). -> (methods, model or
    None)"""
    from egopose.infer.estimate import EstimationModel

    methods = tuple(methods)
    if "VGAIL" not in methods:
        return methods, None
    where = Path(vgail) if vgail else default_vgail_dir()
    if not vgail and not explicit and not (where / "policy").is_dir():
        note("egopose: VGAIL left out: no shipped VGAIL model")
        return tuple(n for n in methods if n != "VGAIL"), None
    v = EstimationModel.load(where)
    held, v_held = model.meta.get("held_out_subject"), v.meta.get("held_out_subject")
    if held != v_held:
        if explicit or vgail:
            raise InputError(where / "model.json", f"VGAIL model held out subject {v_held}, the estimation model "
                             f"{held}: score models of one protocol")
        note(f"egopose: VGAIL left out: the shipped one held out subject {v_held}, {model.path} holds out {held}")
        return tuple(n for n in methods if n != "VGAIL"), None
    return methods, v


def train_pathpose(out: str | Path, data: str | Path | None = None, held_out: str | None = None,
                   encoder: str | Path | None = None, model: str | Path | None = None, seed: int = 0,
                   progress: bool = True, echo: Echo = print, note: Echo = stderr):
    """``egopose train pathpose``: the PathPose bank (:mod:`egopose.models.pathpose`) from the cross-subject
    training takes (every subject but ``held_out``: their first 80 %, lab video), ψ from ``encoder`` (default:
    ``model``'s, the shipped estimator's); K and λ chosen by leave-people-out validation on those takes.
    Returns the bank."""
    from egopose.data.protocols import held_out_subject, training_takes
    from egopose.features.cnn import read_encoder_meta
    from egopose.models.estimator import read_model_meta
    from egopose.eval.metrics import pose_error_per_frame
    from egopose.models.pathpose import PathPoseConfig, fit_bank, save_pathpose, select_config
    from egopose.models.regressor import integrate_states
    from egopose.pipelines.forecast import _training_psi
    from egopose.sim.features import StateLayout, state_vector

    out = check_output_path(out, "dir", "--out")
    est_dir = Path(model) if model else default_model_dir()
    enc = Path(encoder) if encoder else est_dir / "encoder"
    enc_sha = read_encoder_meta(enc)["weights_sha256"]  # a missing or damaged encoder stops here
    ds = open_dataset(data, progress=progress)
    held = held_out_subject(ds, held_out or read_model_meta(est_dir).get("held_out_subject"))
    takes = training_takes(ds, held)
    t0 = time.time()
    psi = _training_psi(ds, takes, enc, progress, note)
    seqs, qpos = [], []
    for n in takes:
        t = ds.take(n)
        if len(psi[n]) != t.num_frames:
            raise InputError(ds.video_dir("lab", n), f"{len(psi[n])} frames of ψ for {t.num_frames} frames of motion")
        seqs.append((psi[n], state_vector(t.qpos, t.qvel)))
        qpos.append(t.qpos)
    people = [ds.entry(n)["subject"] for n in takes]
    layout = StateLayout((seqs[0][1].shape[1] - 11) // 2)

    def frame_errors(i: int, z_hat):  # E_pose's per-frame term of the integrated estimate
        return pose_error_per_frame(integrate_states(z_hat, layout, ds.fps), qpos[i])

    cfg, table = select_config(seqs, people, takes, frame_errors, PathPoseConfig(), seed=seed)
    command = "egopose " + " ".join(sys.argv[1:]) if len(sys.argv) > 1 else "egopose train pathpose"
    bank = fit_bank(seqs, cfg, seed, {"dataset": str(ds.path), "held_out_subject": held, "training_takes": list(takes),
                                      "encoder_source": str(enc), "encoder_sha256": enc_sha, "validation": table,
                                      "command": command})
    save_pathpose(out, bank)
    best = min(table, key=lambda r: r["E_pose"]) if table else None
    echo(f"wrote {out} ({len(bank.states)} training frames of {len(takes)} takes; K = {cfg.candidates}, "
         f"λ = {cfg.smoothness:g}" + (f", leave-people-out E_pose {best['E_pose']:.3f}" if best else "") +
         f"; {time.time() - t0:.0f} s)")
    return bank


def evaluate(out: str | Path, protocols: Sequence[str] = PROTOCOLS, model: str | Path | None = None,
             data: str | Path | None = None, frames: int | None = None, ablation: bool = True,
             command: str | None = None, methods: Sequence[str] | None = None, progress: bool = True,
             echo: Echo = print, pathpose: str | Path | None = None, vgail: str | Path | None = None) -> list[Path]:
    """``egopose eval``: Table 1 (estimation) on each protocol — ``estimation.md``, ``.csv``, per-take CSV and a
    per-joint plot per protocol in ``out``. ``methods``: names of :data:`~egopose.eval.experiments.METHODS`
    (default: all of them, the streaming rows included; without ``ablation`` only Ours, PoseReg and PathPose).
    ``pathpose``: PathPose's bank, ``vgail``: VGAIL's model (default: the shipped ones). ``command`` is recorded in the tables (default:
    this process's)."""
    from egopose.eval.experiments import METHODS, plot_per_joint, run_protocol, table_markdown, write_tables
    from egopose.infer.estimate import EstimationModel
    from egopose.models.estimator import check_model_dataset

    check_output_path(out, "dir", "--out")
    m = EstimationModel.load(model or default_model_dir())
    ds = open_dataset(data, progress=progress)
    check_model_dataset(m.path, m.meta, ds)
    ensure_video(ds, protocols, m.meta.get("held_out_subject"), progress=progress)
    explicit = bool(methods)
    if methods:
        unknown = [n for n in methods if n not in METHODS]
        if unknown:
            raise InputError(None, f"unknown method {unknown[0]!r}; choose from: {', '.join(METHODS)}")
        methods = tuple(methods)
    else:
        methods = tuple(METHODS) if ablation else ("Ours", "PoseReg", "PathPose", "VGAIL")
    methods, bank = pathpose_for(m, pathpose, methods, explicit)
    methods, vg = vgail_for(m, vgail, methods, explicit)
    out = Path(out)
    tables, per_take = {}, {}
    for proto in protocols:
        tables[proto], per_take[proto] = run_protocol(m, ds, proto, methods, frames, progress=progress, pathpose=bank,
                                                      vgail=vg)
        echo(table_markdown(tables[proto], proto))
        plot_per_joint(out / f"per_joint_{proto}.png", per_take[proto], m.humanoid,
                       f"Per-joint error, {proto} protocol")
    if command is None:
        command = "egopose eval " + " ".join(sys.argv[2:]) if len(sys.argv) > 2 else "egopose eval"
    info = {"model": str(m.path), "dataset": str(ds.path), "held-out subject": m.meta.get("held_out_subject"),
            "frames per take": frames or "all", "command": command}
    if bank is not None:
        info["PathPose bank"] = str(Path(pathpose) if pathpose else default_pathpose_dir())
    if vg is not None:
        info["VGAIL model"] = str(vg.path)
    paths = write_tables(out, tables, per_take, info)
    echo("wrote " + ", ".join(str(p) for p in paths) + f" and {out}/per_joint_<protocol>.png")
    return paths


def demo(out: str | Path = "egopose-demo", data: str | Path | None = None, frames: int | None = None,
         model: str | Path | None = None, progress: bool = True, echo: Echo = print) -> Path:
    """``egopose demo``: the main job end to end on the embedded data (see ``egopose demo --help``)."""
    from tqdm import tqdm

    from egopose.data.build import build_embedded, default_dataset_dir
    from egopose.data.protocols import eval_set
    from egopose.eval.experiments import (OFFLINE_METHODS, combine, evaluate_take, plot_per_joint, table_markdown,
                                          write_tables)
    from egopose.features.flow import load_frames
    from egopose.infer.estimate import EstimationModel
    from egopose.models.estimator import check_model_dataset
    from egopose.video.render import render_dataset
    from egopose.viz.contact_sheet import contact_sheet
    from egopose.viz.estimate_video import render_estimate_video

    out = check_output_path(out, "dir", "--out")
    t0 = time.time()
    m = EstimationModel.load(model or default_model_dir())
    ds = build_embedded(data or default_dataset_dir(), progress=progress)
    echo(ds.summary())
    echo(f"\nbuilt {ds.path} in {time.time() - t0:.1f} s")
    check_model_dataset(m.path, m.meta, ds)
    held = m.meta.get("held_out_subject")
    train = [n for s in ds.subjects for n in ds.split("single-subject", s)["train"]]
    take = min(train, key=lambda n: ds.entry(n)["num_frames"])  # the shortest: a quick look at the data
    out.mkdir(exist_ok=True)
    res = render_mocap_take(take, out / f"{take}", str(ds.path), min(frames or 150, 150), (480, 360),
                            progress=progress)
    echo(f"wrote {res['mp4']} and {res['png']} ({res['frames']} frames of take {take} beside its source skeleton)")
    dirs = [render_dataset(ds.path, fam, seed=0, takes=[take], progress=progress)[0] for fam in ("lab", "wild")]
    sheet = contact_sheet(dirs[0], dirs[1], out / f"{take}_video.png", frames=6)
    echo(f"wrote {dirs[0]} and {dirs[1]} (egocentric video, side view, keypoints) and the contact sheet {sheet}")

    es = eval_set(ds, "cross-subject", held)
    ensure_video(ds, ["cross-subject"], held, progress=progress)
    echo(f"\nestimating the held-out subject {held}'s takes ({', '.join(es.takes)}) from lab video with "
         f"{m.path} ...")
    methods, bank = pathpose_for(m, None, OFFLINE_METHODS, explicit=False)
    methods, vg = vgail_for(m, None, methods, explicit=False)
    t1 = time.time()
    results = [evaluate_take(m, ds, n, es.family, methods, frames=frames, keep_qpos=True, pathpose=bank, vgail=vg)
               for n in tqdm(es.takes, desc="estimate", unit="take", disable=not progress)]
    n_frames = sum(r.frames for r in results)
    t_est = time.time() - t1
    table = combine(results)
    echo(table_markdown(table, f"cross-subject (subject {held}, {n_frames} frames; estimated in {t_est:.1f} s, all "
                               f"{len(table)} methods)"))
    write_tables(out, {"cross-subject": table}, {"cross-subject": results},
                 {"model": str(m.path), "dataset": str(ds.path), "held-out subject": held,
                  "frames per take": frames or "all", "command": "egopose demo"})
    plot_per_joint(out / "per_joint_cross-subject.png", results, m.humanoid,
                   f"Per-joint error, held-out subject {held}")
    first = results[0]
    ego = load_frames(ds.video_dir(es.family, first.take))
    mp4 = render_estimate_video(m.humanoid, first.qpos["Ours"], ds.take(first.take).qpos[:first.frames], ego,
                                out / f"{first.take}_estimate.mp4", title="(Ours)", resets=first.resets["Ours"],
                                progress=progress)
    echo(f"wrote {out}/estimation.md, {out}/estimation.csv, {out}/per_joint_cross-subject.png and {mp4} "
         "(egocentric input | estimate | ground truth)")
    from egopose.pipelines.forecast import demo_forecast

    demo_forecast(out, m, ds, es, frames, progress=progress, echo=echo)
    echo(f"demo done in {time.time() - t0:.1f} s")
    return out
