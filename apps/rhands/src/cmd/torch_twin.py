"""The PyTorch twin of rhands' networks, for `rhands bench relight` (docs/ARCHITECTURE.md,
"PyTorch twin").

rhands writes a folder with `manifest.json` and raw little-endian fp32 tensors and runs this script
with the pinned torch wheel's own Python. The script prints one JSON line of checks (its outputs
against the ones rhands wrote), then times one repetition of each case named on a line of stdin
and answers with one JSON line, so that rhands alternates its own repetitions with the twin's. The script
builds the same networks from the same weights with torch.nn.functional (weight-normalised 3x3
convolutions with an untied bias, LeakyReLU 0.2, bilinear x2 / x0.5 resizes, the U-Net's skip
concatenations), in the same precision and thread count and with the same memory layouts (a
convolution takes its weight in its input's layout, as rhands' does; a concatenation of mixed
layouts is contiguous, as libtorch makes it). The cases:

  - the student decoder forward with weights prepared once (rhands' frozen path), and one
    training step of a decoder of the same shapes (in the training layout);
  - the U-Net forward (teacher and GGX share it), weights prepared once;
  - one U-Net training step (in the training layout): the weight norm recomputed, forward,
    mean square, backward;
  - a square GEMM in the same precision: the practical peak the decoder's FLOP/s is compared to.

Nothing is downloaded and numpy is not needed.
"""

import json
import sys
import time

import torch
import torch.nn.functional as F


def load(folder, entry):
    with open(f"{folder}/{entry['file']}", "rb") as f:
        data = bytearray(f.read())
    return torch.frombuffer(data, dtype=torch.float32).reshape(entry["shape"]).clone()


def layout(x, channels_last):
    return x.contiguous(memory_format=torch.channels_last) if channels_last else x.contiguous()


def is_channels_last(x):
    """rhands' test of the layout (layers.rs, `is_channels_last`)."""
    return x.dim() == 4 and x.stride(1) == 1 and x.shape[1] > 1


def effective_weight(v, g):
    norm = v.flatten(1).norm(dim=1, keepdim=True).clamp_min(1e-12)
    return v * (g.unsqueeze(1) / norm).view(-1, 1, 1, 1)


class Conv:
    """rhands' `WnConv2d`: frozen (weight and bias prepared once in both layouts) or trainable
    (the weight norm recomputed and laid out on every call, as `forward_reference` does)."""

    def __init__(self, folder, spec, dtype, trainable):
        self.kernel = spec["kernel"]
        self.v = load(folder, spec["v"])
        self.g = load(folder, spec["g"])
        self.bias = load(folder, spec["bias"])
        self.dtype = dtype
        if trainable:
            for t in (self.v, self.g, self.bias):
                t.requires_grad_(True)
        else:
            with torch.no_grad():
                w = effective_weight(self.v, self.g).to(dtype)
                b = self.bias.to(dtype).unsqueeze(0)
                self.frozen_wb = {cl: (layout(w, cl), layout(b, cl)) for cl in (False, True)}

    def params(self):
        return [self.v, self.g, self.bias]

    def frozen(self, x):
        w, b = self.frozen_wb[is_channels_last(x)]
        return F.conv2d(x, w, None, padding=self.kernel // 2) + b

    def training(self, x):
        w = layout(effective_weight(self.v, self.g).to(self.dtype), is_channels_last(x))
        return F.conv2d(x, w, None, padding=self.kernel // 2) + self.bias.to(self.dtype).unsqueeze(0)


def leaky(x):
    return F.leaky_relu(x, 0.2)


def resize(x, factor):
    h, w = round(x.shape[2] * factor), round(x.shape[3] * factor)
    return F.interpolate(x, size=(h, w), mode="bilinear", align_corners=False)


def decoder_forward(convs, upsample_before, x, frozen=True):
    for i, c in enumerate(convs):
        if i in upsample_before:
            x = resize(x, 2.0)
        x = c.frozen(x) if frozen else c.training(x)
        if i + 1 < len(convs):
            x = leaky(x)
    return x


def unet_forward(encoder, decoder, x, joint, frozen=True):
    run = (lambda c, t: c.frozen(t)) if frozen else (lambda c, t: c.training(t))
    skips = []
    for k, c in enumerate(encoder):
        if k > 0:
            x = resize(x, 0.5)
        x = leaky(run(c, x))
        skips.append(x)
    x = torch.cat([x, joint], 1)
    for i, c in enumerate(decoder):
        if i > 0:
            x = torch.cat([resize(x, 2.0), skips[len(encoder) - 1 - i]], 1)
        x = run(c, x)
        if i + 1 < len(decoder):
            x = leaky(x)
    return x


def once_ms(f):
    start = time.perf_counter()
    f()
    return (time.perf_counter() - start) * 1e3


def rel_diff(a, b):
    a, b = a.float(), b.float()
    return float((a - b).abs().max() / b.abs().max().clamp_min(1e-30))


def main():
    folder = sys.argv[1]
    with open(f"{folder}/manifest.json") as f:
        m = json.load(f)
    torch.set_num_threads(m["threads"])
    dtype = {"fp32": torch.float32, "bf16": torch.bfloat16}[m["precision"]]
    checks = {"torch": torch.__version__, "threads": torch.get_num_threads()}

    def tensor(entry):
        """A tensor rhands wrote, in the precision and layout rhands gave it."""
        return layout(load(folder, entry).to(dtype), entry["channels_last"])

    d, u = m["decoder"], m["unet"]
    ups = d["upsample_before"]
    with torch.no_grad():
        convs = [Conv(folder, c, dtype, False) for c in d["convs"]]
        x = tensor(d["input"])
        checks["decoder_rel_diff"] = rel_diff(decoder_forward(convs, ups, x), load(folder, d["output"]))
        enc = [Conv(folder, c, dtype, False) for c in u["encoder"]]
        dec = [Conv(folder, c, dtype, False) for c in u["decoder"]]
        xu, ju = tensor(u["input"]), tensor(u["joint"])
        checks["unet_rel_diff"] = rel_diff(unet_forward(enc, dec, xu, ju), load(folder, u["output"]))
        n = m["gemm"]["n"]
        a, b = torch.randn(n, n).to(dtype), torch.randn(n, n).to(dtype)

    ds = m["decoder_step"]
    dconvs = [Conv(folder, c, dtype, True) for c in ds["convs"]]
    dparams = [p for c in dconvs for p in c.params()]
    dx = tensor(ds["input"])

    def dstep():
        for p in dparams:
            p.grad = None
        y = decoder_forward(dconvs, ups, dx, frozen=False)
        y.float().square().mean().backward()
        return y

    y = dstep()
    checks["decoder_step_rel_diff"] = rel_diff(y.detach(), load(folder, ds["output"]))
    checks["decoder_step_grad_rel_diff"] = rel_diff(dconvs[0].v.grad, load(folder, ds["grad_conv0_v"]))

    tenc = [Conv(folder, c, dtype, True) for c in u["encoder"]]
    tdec = [Conv(folder, c, dtype, True) for c in u["decoder"]]
    params = [p for c in tenc + tdec for p in c.params()]

    xs = tensor(u["step_input"])

    def step():
        for p in params:
            p.grad = None
        y = unet_forward(tenc, tdec, xs, ju, frozen=False)
        y.float().square().mean().backward()
        return y

    y = step()
    checks["unet_step_rel_diff"] = rel_diff(y.detach(), load(folder, u["output"]))
    checks["unet_step_grad_rel_diff"] = rel_diff(tenc[0].v.grad, load(folder, u["grad_enc0_v"]))

    def no_grad(f):
        def run():
            with torch.no_grad():
                f()

        return run

    cases = {
        "decoder_ms": no_grad(lambda: decoder_forward(convs, ups, x).sum().item()),
        "unet_forward_ms": no_grad(lambda: unet_forward(enc, dec, xu, ju).sum().item()),
        "decoder_step_ms": dstep,
        "unet_step_ms": step,
        "gemm_ms": no_grad(lambda: torch.mm(a, b).sum().item()),
    }
    # One line of checks, then one timed repetition per case name read from stdin, so that rhands
    # can alternate its repetitions with the twin's.
    print(json.dumps(checks), flush=True)
    for line in sys.stdin:
        name = line.strip()
        if name not in cases:
            print(json.dumps({"error": f"unknown case {name!r}"}), flush=True)
            continue
        print(json.dumps({name: once_ms(cases[name])}), flush=True)


if __name__ == "__main__":
    main()
