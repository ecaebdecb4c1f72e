"""The kernel MLP's cost per control step: torch, Warp one-thread-per-neuron, Warp tiled, host layers; one run.

    python benchmarks/mlp_speed.py [--kernel kresl_warp/pretrained/kernel_base.pt] [--rows 16,128,256]
                                   [--device cpu] [--repeats 100]

For each batch size (rows = envs for kernel-base/ext) it times, side by side in one process:

* ``torch``: the checkpoint's ``KernelMLP.forward`` under ``no_grad`` (one intra-op thread on the
  CPU, as a training rank or an evaluation process runs it);
* ``per-neuron``: the Warp layer before the tiled one, a thread per output neuron
  (``y[i, j] = b[j] + sum_k W[j, k] x[i, k]``), kept here as the baseline;
* ``tiled``: :class:`kresl_warp.pipeline.WarpMLP` with the tiled Warp layers (``kernels/mlp.py``;
  what the pipeline runs on a GPU);
* ``host``: :class:`kresl_warp.pipeline.WarpMLP` as the pipeline runs it on the CPU, its dense
  layers torch host calls on the Warp arrays (``host_dense``).

and checks that every Warp path gives torch's feet to 1e-4 m. Prints ms per evaluation.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
import warp as wp

from kresl_warp.envs.prior import load_prior
from kresl_warp.kernels.mlp import denormalise_kernel, normalise_kernel
from kresl_warp.pipeline import WarpMLP
from kresl_warp.pretrained import kernel_path


@wp.kernel
def per_neuron_kernel(x: wp.array2d[float], weight: wp.array2d[float], bias: wp.array[float], relu: int,
                      y: wp.array2d[float]):
    """The baseline layer: one thread per (row, output neuron); weight (out, in) as in torch."""
    i, j = wp.tid()
    acc = bias[j]
    for k in range(weight.shape[1]):
        acc += weight[j, k] * x[i, k]
    if relu != 0 and acc < 0.0:
        acc = 0.0
    y[i, j] = acc


class PerNeuronMLP:
    """The baseline: the same network with :data:`per_neuron_kernel` layers."""

    def __init__(self, model, rows: int, device):
        linears = [m for m in model.net if isinstance(m, torch.nn.Linear)]
        to = lambda t: wp.array(t.detach().cpu().numpy().astype(np.float32), dtype=float, device=device)  # noqa: E731
        self.device, self.rows = device, rows
        self.w, self.b = [to(m.weight) for m in linears], [to(m.bias) for m in linears]
        self.stats = [to(t) for t in (model.in_mean, model.in_std, model.out_mean, model.out_std)]
        self.x = wp.zeros((rows, model.in_dim), dtype=float, device=device)
        self.h = [wp.zeros((rows, w.shape[0]), dtype=float, device=device) for w in self.w]
        self.y = wp.zeros((rows, model.out_dim), dtype=float, device=device)

    def launch(self, rows_in: wp.array) -> wp.array:
        d, (im, is_, om, os_) = self.device, self.stats
        wp.launch(normalise_kernel, dim=rows_in.shape, inputs=[rows_in, im, is_], outputs=[self.x], device=d)
        x = self.x
        for k, (w, b) in enumerate(zip(self.w, self.b)):
            wp.launch(per_neuron_kernel, dim=(self.rows, w.shape[0]), inputs=[x, w, b, int(k < len(self.w) - 1)],
                      outputs=[self.h[k]], device=d)
            x = self.h[k]
        wp.launch(denormalise_kernel, dim=self.y.shape, inputs=[x, om, os_], outputs=[self.y], device=d)
        return self.y


def timed(fn, repeats: int, sync) -> float:
    """Milliseconds per call of ``fn`` (three warm-up calls first)."""
    for _ in range(3):
        fn()
    sync()
    t = time.perf_counter()
    for _ in range(repeats):
        fn()
    sync()
    return (time.perf_counter() - t) / repeats * 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kernel", default=str(kernel_path("base")))
    ap.add_argument("--rows", default="16,128,256")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--repeats", type=int, default=100)
    a = ap.parse_args()
    wp.init()
    torch.set_num_threads(1)
    tdev = str(wp.device_to_torch(a.device))
    model = load_prior(a.kernel, tdev)
    if model.variant == "ind":
        raise SystemExit("error: give a kernel-base or kernel-ext checkpoint (rows = envs)")
    sync_t = (lambda: torch.cuda.synchronize()) if tdev.startswith("cuda") else (lambda: None)
    print(f"{model.variant} kernel, {model.depth} x {model.hidden} hidden, device {a.device}; ms per evaluation")
    print(f"{'rows':>6} {'torch':>9} {'per-neuron':>11} {'tiled':>9} {'host':>9}  max |Warp - torch| [m]")
    rng = np.random.default_rng(0)
    for n in (int(r) for r in a.rows.split(",")):
        feats = np.zeros((n, model.in_dim), np.float32)
        feats[:, :3] = rng.uniform(-0.4, 0.4, (n, 3))
        feats[:, 3:7] = rng.uniform(0.0, 2.0, (n, 4))
        if model.in_dim > 7:
            feats[:, 7:] = rng.uniform(0.05, 0.25, (n, model.in_dim - 7))
        ft = torch.as_tensor(feats, device=tdev)
        args = (ft[:, 0:2], ft[:, 2], ft[:, 3:7], *(ft[:, 7 + k] if model.in_dim > 7 else ft[:, 0] for k in range(2)))
        rows = wp.array(feats, dtype=float, device=a.device)
        old, new = PerNeuronMLP(model, n, a.device), WarpMLP(model, n, a.device, host_dense=False)
        host = WarpMLP(model, n, a.device)
        with torch.no_grad():
            ref = model(*args).cpu().numpy()
            t_torch = timed(lambda: model(*args), a.repeats, sync_t)
        t_old = timed(lambda: old.launch(rows), max(a.repeats // 10, 3), wp.synchronize)
        t_new = timed(lambda: new.launch(rows), a.repeats, wp.synchronize)
        t_host = timed(lambda: host.launch(rows), a.repeats, wp.synchronize)
        err = max(float(np.abs(m.y.numpy() - ref).max()) for m in (old, new, host))
        if err > 1e-4:
            raise SystemExit(f"error: a Warp MLP differs from torch by {err:.2e} m at {n} rows")
        print(f"{n:>6} {t_torch:>9.3f} {t_old:>11.3f} {t_new:>9.3f} {t_host:>9.3f}  {err:.1e}")


if __name__ == "__main__":
    main()
