"""Video-path throughput on this machine: optical flow, the flow CNN, egocentric rendering.

    .venv/bin/python benchmarks/bench_video.py              # everything (~1 min on 2 cores)
    .venv/bin/python benchmarks/bench_video.py --flow-only  # the flow accuracy/speed table only

Prints the machine, library versions, then tables of ms/frame and frames/s (median of repeats).
Flow accuracy is the mean end-point error (px) against known synthetic motion (see
:mod:`egopose.features.flow`). The streaming target is flow + CNN (batch 1) under 10 ms per frame.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time

import cv2
import numpy as np
import torch

import egopose  # noqa: F401  (sets the headless GL default before MuJoCo loads)

from egopose.features.cnn import EncoderConfig, FlowEncoder
from egopose.features.flow import (FlowConfig, FlowEstimator, affine_pair, rotation_zoom_matrix, shift_matrix,
                                   synthetic_texture, to_gray)

SIZE = 128
FLOW_CONFIGS = [FlowConfig("dis", "ultrafast"), FlowConfig("dis", "fast"), FlowConfig("dis", "medium"),
                FlowConfig("dis", "fast", finest_scale=1), FlowConfig("dis", "medium", finest_scale=0),
                FlowConfig("farneback")]
MOTIONS = {"shift 1.3,-0.7": shift_matrix(1.3, -0.7), "shift 9.5,-6.2": shift_matrix(9.5, -6.2),
           "rot 2° zoom 2%": rotation_zoom_matrix(SIZE, 2.0, 1.02), "rot 5° zoom 5%": rotation_zoom_matrix(SIZE, 5.0, 1.05)}
BORDER = 16


def machine() -> str:
    model = "unknown CPU"
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    load = " ".join(f"{x:.2f}" for x in os.getloadavg())
    return (f"machine: {model}, {cores} cores available ({os.cpu_count()} online), load average {load} "
            f"(other work on the same cores slows every number below); {platform.system()} "
            f"{platform.release()}\npython {platform.python_version()}, torch {torch.__version__}, "
            f"opencv {cv2.__version__}, numpy {np.__version__}")


def timed(fn, repeat: int, inner: int) -> tuple[float, float]:
    """(best, median) seconds per call of ``fn`` over ``repeat`` rounds of ``inner`` calls, after warm-up.

    The CPUs are shared: the best round is what the machine can do, the median what it did.
    """
    for _ in range(3):
        fn()
    rounds = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(inner):
            fn()
        rounds.append((time.perf_counter() - t0) / inner)
    return min(rounds), statistics.median(rounds)


def flow_table(repeat: int) -> dict[str, float]:
    textures = [synthetic_texture(SIZE, seed) for seed in range(3)]
    print(f"\nOptical flow at {SIZE}x{SIZE} (EPE = mean end-point error in px over the interior, {BORDER} px border "
          f"excluded, 3 textures; cv2 threads {cv2.getNumThreads()})")
    head = f"{'method':<22}" + "".join(f"{m:>16}" for m in MOTIONS) + f"{'ms best':>9}{'ms median':>10}{'fps best':>9}"
    print(head + "\n" + "-" * len(head))
    ms = {}
    for cfg in FLOW_CONFIGS:
        est = FlowEstimator(cfg)
        epe = []
        for M in MOTIONS.values():
            errs = []
            for tex in textures:
                f0, f1, gt = affine_pair(tex, M)
                flow = est.pair(to_gray(f0), to_gray(f1))
                errs.append(np.linalg.norm(flow - gt, axis=-1)[BORDER:-BORDER, BORDER:-BORDER].mean())
            epe.append(float(np.mean(errs)))
        g0, g1 = to_gray(f0), to_gray(f1)
        best, med = timed(lambda: est.pair(g0, g1), repeat, 20)
        ms[cfg.label()] = best * 1e3
        print(f"{cfg.label():<22}" + "".join(f"{e:>16.3f}" for e in epe) + f"{best * 1e3:>9.2f}{med * 1e3:>10.2f}"
              f"{1 / best:>9.0f}")
    default = FlowConfig().label()
    print(f"default: {default}")
    return ms


def count_macs(model: torch.nn.Module, x: torch.Tensor) -> int:
    macs = []

    def hook(m, inp, out):
        if isinstance(m, torch.nn.Conv2d):
            macs.append(out.numel() * m.in_channels // m.groups * m.kernel_size[0] * m.kernel_size[1])
        elif isinstance(m, torch.nn.Linear):
            macs.append(out.numel() * m.in_features)

    hs = [m.register_forward_hook(hook) for m in model.modules() if isinstance(m, (torch.nn.Conv2d, torch.nn.Linear))]
    with torch.no_grad():
        model(x)
    for h in hs:
        h.remove()
    return sum(macs) // x.shape[0]


def cnn_table(repeat: int, widths: list[int], threads: list[int]) -> dict[tuple[int, int, int], float]:
    """ms/frame (best round) keyed by (width, batch, torch threads)."""
    print(f"\nFlow CNN (ResNet-18 blocks, input 2x{SIZE}x{SIZE}, eval, no grad)")
    head = (f"{'width':<14}{'params':>10}{'MMAC/frame':>12}{'threads':>8}{'batch':>7}{'ms best':>9}{'ms median':>10}"
            f"{'fps best':>9}")
    print(head + "\n" + "-" * len(head))
    ms = {}
    for w in widths:
        torch.manual_seed(0)
        model = FlowEncoder(EncoderConfig(width=w)).eval()
        params = sum(p.numel() for p in model.parameters())
        mmac = count_macs(model, torch.zeros(1, 2, SIZE, SIZE)) / 1e6
        label = f"{w}" + (" (ResNet-18)" if w == 64 else " (default)" if w == EncoderConfig().width else "")
        for n in threads:
            torch.set_num_threads(n)
            for batch in (1, 32):
                x = torch.randn(batch, 2, SIZE, SIZE)
                with torch.no_grad():
                    best, med = timed(lambda: model(x), repeat, max(1, 8 // batch))
                best, med = best / batch, med / batch
                ms[(w, batch, n)] = best * 1e3
                print(f"{label:<14}{params / 1e6:>9.2f}M{mmac:>12.0f}{n:>8}{batch:>7}{best * 1e3:>9.2f}"
                      f"{med * 1e3:>10.2f}{1 / best:>9.0f}")
    return ms


def render_table(frames: int) -> None:
    """Egocentric frames of an embedded take in its lab scene, by :func:`egopose.video.render.render_take`."""
    print(f"\nEgocentric rendering at {SIZE}x{SIZE} ({frames} frames of an embedded take, lab scene, no side view)")
    try:
        from egopose.video.render import RenderConfig, render_take
    except ImportError as e:
        print(f"skipped: egopose.video.render not importable ({e})")
        return
    import tempfile

    from egopose.data.build import build_embedded
    from egopose.data.dataset import Dataset
    from egopose.humanoid.model import Humanoid

    with tempfile.TemporaryDirectory() as tmp:
        build_embedded(tmp, progress=False)
        ds = Dataset(tmp)
        qpos = ds.take(ds.take_names[0]).qpos[:frames]
    t0 = time.perf_counter()
    res = render_take(Humanoid.load(), qpos, "lab", 0, (SIZE, SIZE), config=RenderConfig(side=False, mp4=False))
    total = (time.perf_counter() - t0) / len(qpos)
    ego = res["meta"]["ms_per_frame"]["ego"]
    print(f"backend {res['meta']['backend']}: {ego:.2f} ms/frame rendering ({1e3 / ego:.0f} frames/s), "
          f"{total * 1e3:.2f} ms/frame with scene building and kinematics ({1 / total:.0f} frames/s)")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--flow-only", action="store_true", help="only the flow table")
    ap.add_argument("--threads", type=int, default=2, help="OpenCV threads, and torch's first setting (default 2)")
    ap.add_argument("--repeat", type=int, default=7, help="timing rounds (best and median reported)")
    ap.add_argument("--widths", type=int, nargs="+", default=[16, 32, 64], help="CNN base widths to time")
    ap.add_argument("--render-frames", type=int, default=100)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)
    print(machine())
    print("command: " + " ".join([os.path.basename(sys.executable), *sys.argv]))
    flow_ms = flow_table(args.repeat)
    if args.flow_only:
        return 0
    cnn_ms = cnn_table(args.repeat, args.widths, sorted({args.threads, 1}, reverse=True))
    render_table(args.render_frames)
    print()
    w = EncoderConfig().width
    for (width, batch, n), cnn in sorted(cnn_ms.items()):
        if width == w and batch == 1:
            total = flow_ms[FlowConfig().label()] + cnn
            verdict = "met" if total < 10.0 else "NOT met"
            print(f"streaming path (flow {FlowConfig().label()} + CNN width {w}, batch 1, torch threads {n}): "
                  f"{total:.2f} ms/frame (best rounds) -> target < 10 ms {verdict}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
