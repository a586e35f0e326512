"""ONNX export of the flow CNN and the policy, run with ONNX Runtime (optional: ``pip install egopose[stream]``).

PyTorch (the CNN) and NumPy (the policy, :class:`~egopose.rl.checkpoint.InferencePolicy`) stay the reference;
tests/test_stream.py checks that the ONNX Runtime outputs agree with them. ``benchmarks/bench_stream.py``
measures both on this CPU; streaming uses ONNX Runtime for the CNN when it is installed (``--backend auto``,
the CNN one frame at a time is several times faster there: docs/stream.md), and the policy in NumPy
unless asked (``--backend onnx``): its two small MLPs gain nothing from a runtime call each.

Exported files are cached under ``$EGOPOSE_HOME/onnx/`` by the sha256 of the weights they come from, written
atomically.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from egopose.io import atomic_path

BACKENDS = ("auto", "torch", "onnx")


def available() -> bool:
    """Whether ONNX export and ONNX Runtime are installed (the ``stream`` extra)."""
    try:
        import onnx  # noqa: F401
        import onnxruntime  # noqa: F401
    except ImportError:
        return False
    return True


def cache_dir() -> Path:
    """``$EGOPOSE_HOME/onnx``."""
    from egopose.data.build import egopose_home

    return egopose_home() / "onnx"


def _session(path: Path, threads: int = 1):
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    return ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])


def _export(module, example, path: Path, names: tuple[str, str]) -> Path:
    import warnings

    import torch

    if path.exists():
        return path
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp, torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # the TorchScript exporter: no extra dependencies
        torch.onnx.export(module.eval(), example, str(tmp), input_names=[names[0]], output_names=[names[1]],
                          dynamic_axes={names[0]: {0: "n"}, names[1]: {0: "n"}}, opset_version=17, dynamo=False)
    return path


def export_cnn(trained_encoder, path: str | Path | None = None) -> Path:
    """The flow encoder as ONNX: input ``flow`` (N, 2, H, W) float32, output ``psi`` (N, F)."""
    import torch

    sha = trained_encoder.weights_sha256 or hashlib.sha256(
        b"".join(v.numpy().tobytes() for v in trained_encoder.encoder.state_dict().values())).hexdigest()
    path = Path(path) if path else cache_dir() / f"cnn_{sha[:16]}.onnx"
    return _export(trained_encoder.encoder, torch.zeros(1, 2, 128, 128), path, ("flow", "psi"))


class OnnxCNN:
    """ψ of one flow field with ONNX Runtime: (H, W, 2) normalised -> (F,) float32 (as :class:`TorchCNN
    <egopose.stream.estimator.TorchCNN>`)."""

    name = "onnx"

    def __init__(self, trained_encoder, path: str | Path | None = None, threads: int = 1):
        self.path = export_cnn(trained_encoder, path)
        self.sess = _session(self.path, threads)

    def __call__(self, flow: np.ndarray) -> np.ndarray:
        x = np.ascontiguousarray(np.asarray(flow, np.float32).transpose(2, 0, 1)[None])
        return self.sess.run(None, {"flow": x})[0][0]


def _mlp_module(layers, mean: np.ndarray, std: np.ndarray, clip: float):
    """A torch module computing mlp_forward(layers, normalize(obs)) in float32."""
    import torch
    from torch import nn

    class Net(nn.Module):
        def __init__(self):
            super().__init__()
            self.register_buffer("mean", torch.as_tensor(mean, dtype=torch.float32))
            self.register_buffer("std", torch.as_tensor(std, dtype=torch.float32))
            self.clip = float(clip)
            mods = []
            for k, (w, b) in enumerate(layers):
                lin = nn.Linear(w.shape[1], w.shape[0])
                lin.weight.data = torch.as_tensor(w, dtype=torch.float32)
                lin.bias.data = torch.as_tensor(b, dtype=torch.float32)
                mods += [lin] + ([nn.ReLU()] if k < len(layers) - 1 else [])
            self.net = nn.Sequential(*mods)

        def forward(self, obs):
            return self.net(torch.clamp((obs - self.mean) / self.std, -self.clip, self.clip))

    return Net()


class OnnxPolicy:
    """An :class:`~egopose.rl.checkpoint.InferencePolicy` whose ``act`` and ``value`` run in ONNX Runtime
    (float32; the NumPy policy computes in float64)."""

    def __init__(self, policy, folder: str | Path | None = None):
        import torch

        p = policy.params
        blob = b"".join(np.asarray(a).tobytes() for w, b in p.policy + p.value for a in (w, b)) + p.obs_mean.tobytes()
        sha = hashlib.sha256(blob).hexdigest()[:16]
        folder = Path(folder) if folder else cache_dir()
        ex = torch.zeros(1, p.obs_mean.size)
        self.paths = [_export(_mlp_module(layers, p.obs_mean, p.obs_std, p.clip), ex, folder / f"{what}_{sha}.onnx",
                              ("obs", "out")) for what, layers in (("policy", p.policy), ("value", p.value))]
        self._act, self._value = (_session(f) for f in self.paths)
        self.params, self.path, self.inner = p, policy.path, policy

    @property
    def obs_dim(self) -> int:
        """S: the size of the observation the policy reads."""
        return self.inner.obs_dim

    @property
    def env(self):
        """The :class:`~egopose.sim.env.EnvConfig` the policy was trained in (gains, ranges, velocity target):
        inference simulates in the same physics."""
        return self.inner.env

    def act(self, obs: np.ndarray) -> np.ndarray:
        """The policy's mean action. obs (N, S) -> (N, A) float64"""
        return self._act.run(None, {"obs": np.asarray(obs, np.float32)})[0].astype(np.float64)

    def value(self, obs: np.ndarray) -> np.ndarray:
        """V(s). obs (N, S) -> (N,) float64"""
        return self._value.run(None, {"obs": np.asarray(obs, np.float32)})[0][:, 0].astype(np.float64)
