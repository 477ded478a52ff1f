#!/usr/bin/env python3
"""Exports the MDF denoiser of a model file to ONNX, for compare_runtimes.sh.

A small PyTorch module mirrors the forward pass of model/ARCHITECTURE.md
(noise-level embedding tabulated for every level as the engine does at load,
token concat, in_proj + sinusoidal positions, pre-LN blocks, ln_f, out_proj),
loads the model file's mdf.* tensors, and must reproduce the engine's fp32
ε̂ on the window `mdf_runtime_compare prepare` wrote (the parity line this
prints; the export is refused above --max_rel_err: a benchmark of a different
network is worthless). Then:
  <out>/mdf_fp32.onnx  torch.onnx.export, static shapes [1, T, ·];
  <out>/mdf_int8.onnx  ONNX Runtime's dynamic int8 quantization of the
                       linear layers, written out as its quantizer writes it
                       (onnxruntime.quantization.quantize_dynamic, QInt8
                       weights per output channel — the engine's int8
                       scheme — uint8 activations quantized per call):
                       DynamicQuantizeLinear → MatMulInteger → Cast → Mul,
                       which ONNX Runtime fuses into DynamicQuantizeMatMul.
                       The attention products stay fp32, as in the engine
                       (quantize_dynamic would quantize those as well).
  <out>/identity.onnx  features → features: what one session.run costs in
                       the Node binding with no work in it.

Inputs of the graphs: features float32 [1, T, D], levels int64 [1, T, M];
output eps float32 [1, T, D].

Needs Debian's python3-torch and python3-onnx (no network at run time).
"""

import argparse
import json
import math
import struct
import sys
from pathlib import Path

import numpy as np
import onnx
import torch
from onnx import TensorProto, helper, numpy_helper


def read_safetensors(path):
    """Returns (tensors: name -> float32 ndarray, metadata dict)."""
    data = Path(path).read_bytes()
    (n,) = struct.unpack("<Q", data[:8])
    header = json.loads(data[8 : 8 + n])
    meta = header.pop("__metadata__", {})
    base = 8 + n
    tensors = {}
    for name, info in header.items():
        if info["dtype"] != "F32":
            raise SystemExit(f"{name}: dtype {info['dtype']}, expected F32")
        begin, end = info["data_offsets"]
        tensors[name] = np.frombuffer(
            data, dtype="<f4", count=(end - begin) // 4, offset=base + begin
        ).reshape(info["shape"])
    return tensors, meta


def sinusoidal(positions, dim):
    """[len(positions), dim] in float64, rounded to float32 like the engine."""
    h = dim // 2
    f = np.exp(-math.log(10000.0) * np.arange(h, dtype=np.float64) / h)
    a = np.asarray(positions, dtype=np.float64)[:, None] * f[None, :]
    return np.concatenate([np.sin(a), np.cos(a)], axis=1).astype(np.float32)


class MdfDenoiser(torch.nn.Module):
    """ε̂ = MDF(features, levels) for one batch of equal-length windows."""

    def __init__(self, config, t):
        super().__init__()
        tr = config["transformer"]
        self.d_model = tr["d_model"]
        self.num_heads = tr["num_heads"]
        self.dims = [m["feature_dim"] for m in config["modalities"]]
        self.offsets = np.cumsum([0] + self.dims[:-1]).tolist()
        self.num_levels = config["schedule"]["num_train_steps"]
        self.noise_embed_dim = tr["noise_embed_dim"]
        self.register_buffer("noise_table", torch.zeros(0))
        self.register_buffer(
            "pos", torch.from_numpy(sinusoidal(range(t), self.d_model))
        )
        d, e = self.d_model, tr["noise_hidden_dim"]
        self.noise_fc1 = torch.nn.Linear(self.noise_embed_dim, e)
        self.noise_fc2 = torch.nn.Linear(e, e)
        self.in_proj = torch.nn.Linear(sum(self.dims) + len(self.dims) * e, d)
        self.blocks = torch.nn.ModuleList()
        for _ in range(tr["num_layers"]):
            b = torch.nn.Module()
            b.ln1 = torch.nn.LayerNorm(d, eps=1e-5)
            b.qkv = torch.nn.Linear(d, 3 * d)
            b.proj = torch.nn.Linear(d, d)
            b.ln2 = torch.nn.LayerNorm(d, eps=1e-5)
            b.fc1 = torch.nn.Linear(d, tr["d_ff"])
            b.fc2 = torch.nn.Linear(tr["d_ff"], d)
            self.blocks.append(b)
        self.ln_f = torch.nn.LayerNorm(d, eps=1e-5)
        self.out_proj = torch.nn.Linear(d, sum(self.dims))

    def load(self, tensors):
        def lin(module, name):
            module.weight.data = torch.from_numpy(tensors[name + ".weight"].copy())
            module.bias.data = torch.from_numpy(tensors[name + ".bias"].copy())

        lin(self.noise_fc1, "mdf.noise_emb.fc1")
        lin(self.noise_fc2, "mdf.noise_emb.fc2")
        lin(self.in_proj, "mdf.in_proj")
        for i, b in enumerate(self.blocks):
            p = f"mdf.blocks.{i}"
            for name in ("ln1", "ln2", "fc1", "fc2"):
                lin(getattr(b, name), f"{p}.{name}")
            lin(b.qkv, f"{p}.attn.qkv")
            lin(b.proj, f"{p}.attn.proj")
        lin(self.ln_f, "mdf.ln_f")
        lin(self.out_proj, "mdf.out_proj")
        # e(k) for every level, as the engine tabulates it at load: a Gather
        # in the graph, no per-call MLP (the same work as the engine's).
        with torch.no_grad():
            s = torch.from_numpy(
                sinusoidal(range(self.num_levels), self.noise_embed_dim)
            )
            self.noise_table = self.noise_fc2(
                torch.nn.functional.silu(self.noise_fc1(s))
            )

    def forward(self, features, levels):
        b, t, _ = features.shape
        parts = []
        for m, (off, dim) in enumerate(zip(self.offsets, self.dims)):
            parts.append(features[:, :, off : off + dim])
            parts.append(self.noise_table[levels[:, :, m]])
        h = self.in_proj(torch.cat(parts, dim=-1)) + self.pos[:t]
        nh, dh = self.num_heads, self.d_model // self.num_heads
        for blk in self.blocks:
            qkv = blk.qkv(blk.ln1(h))
            q, k, v = qkv.split(self.d_model, dim=-1)
            q = q.reshape(b, t, nh, dh).transpose(1, 2)
            k = k.reshape(b, t, nh, dh).transpose(1, 2)
            v = v.reshape(b, t, nh, dh).transpose(1, 2)
            att = torch.softmax(q @ k.transpose(-1, -2) / math.sqrt(dh), dim=-1)
            a = (att @ v).transpose(1, 2).reshape(b, t, self.d_model)
            h = h + blk.proj(a)
            h = h + blk.fc2(
                torch.nn.functional.gelu(blk.fc1(blk.ln2(h)), approximate="none")
            )
        return self.out_proj(self.ln_f(h))


def quantize_linear_layers(model):
    """ONNX Runtime's dynamic int8 quantization of every MatMul by a weight."""
    graph = model.graph
    inits = {i.name: i for i in graph.initializer}
    nodes = []
    count = 0
    for node in graph.node:
        w = inits.get(node.input[1]) if node.op_type == "MatMul" else None
        if w is None or len(w.dims) != 2:
            nodes.append(node)
            continue
        wf = numpy_helper.to_array(w).astype(np.float32)  # [in, out]
        scale = np.maximum(np.abs(wf).max(axis=0), 1e-12) / 127.0  # Per column.
        wq = np.clip(np.rint(wf / scale), -127, 127).astype(np.int8)
        p = f"{node.name or node.output[0]}_q{count}"
        count += 1
        graph.initializer.extend(
            [
                numpy_helper.from_array(wq, p + "_W"),
                numpy_helper.from_array(scale.astype(np.float32), p + "_Wscale"),
                numpy_helper.from_array(
                    np.zeros(wf.shape[1], dtype=np.int8), p + "_Wzp"
                ),
            ]
        )
        a = node.input[0]
        nodes += [
            helper.make_node(
                "DynamicQuantizeLinear", [a], [p + "_A", p + "_Ascale", p + "_Azp"]
            ),
            helper.make_node(
                "MatMulInteger",
                [p + "_A", p + "_W", p + "_Azp", p + "_Wzp"],
                [p + "_Y32"],
            ),
            helper.make_node(
                "Cast", [p + "_Y32"], [p + "_Yf"], to=TensorProto.FLOAT
            ),
            helper.make_node("Mul", [p + "_Ascale", p + "_Wscale"], [p + "_S"]),
            helper.make_node("Mul", [p + "_Yf", p + "_S"], [node.output[0]]),
        ]
    used = {i for n in graph.node for i in n.input}
    del graph.node[:]
    graph.node.extend(nodes)
    # The fp32 weights of the quantized MatMuls are no longer read.
    still = {i for n in nodes for i in n.input}
    keep = [i for i in graph.initializer if i.name in still or i.name not in used]
    del graph.initializer[:]
    graph.initializer.extend(keep)
    return count


def rel_err(got, want):
    got, want = np.asarray(got, np.float64), np.asarray(want, np.float64)
    return float(np.linalg.norm(got - want) / np.linalg.norm(want))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", required=True, help="model.safetensors")
    ap.add_argument("--dir", required=True, help="`prepare` folder (input, eps)")
    ap.add_argument("--max_rel_err", type=float, default=1e-4)
    args = ap.parse_args()
    out = Path(args.dir)
    torch.set_num_threads(1)

    tensors, meta = read_safetensors(args.model)
    config = json.loads(meta["config"])
    shape = json.loads((out / "input.json").read_text())
    t, d, m = shape["T"], shape["D"], shape["M"]
    features = np.fromfile(out / "features.f32", dtype="<f4").reshape(1, t, d)
    levels = np.fromfile(out / "levels.i32", dtype="<i4").reshape(1, t, m)
    want = np.fromfile(out / "engine_fp32_eps.f32", dtype="<f4").reshape(1, t, d)

    net = MdfDenoiser(config, t).eval()
    net.load(tensors)
    x = torch.from_numpy(features.copy())
    k = torch.from_numpy(levels.astype(np.int64))
    with torch.no_grad():
        got = net(x, k).numpy()
    err = rel_err(got, want)
    print(
        f"parity: PyTorch mirror vs engine fp32 on the same window: "
        f"rel_err {err:.2e}, max_abs_diff {np.abs(got - want).max():.2e}"
    )
    if not err <= args.max_rel_err:
        sys.exit(f"export_onnx: the mirror is not the engine's network "
                 f"(rel_err {err:.2e} > {args.max_rel_err})")

    fp32 = out / "mdf_fp32.onnx"
    with torch.no_grad():
        torch.onnx.export(
            net, (x, k), str(fp32), input_names=["features", "levels"],
            output_names=["eps"], opset_version=17, do_constant_folding=True,
        )
    model = onnx.load(str(fp32))
    onnx.checker.check_model(model)
    n = quantize_linear_layers(model)
    onnx.checker.check_model(model)
    onnx.save(model, str(out / "mdf_int8.onnx"))

    ident = helper.make_model(
        helper.make_graph(
            [helper.make_node("Identity", ["features"], ["eps"])], "identity",
            [helper.make_tensor_value_info("features", TensorProto.FLOAT, [1, t, d])],
            [helper.make_tensor_value_info("eps", TensorProto.FLOAT, [1, t, d])],
        ),
        opset_imports=[helper.make_opsetid("", 17)],
    )
    onnx.save(ident, str(out / "identity.onnx"))
    print(f"exported {fp32.name}, mdf_int8.onnx ({n} MatMuls quantized), "
          f"identity.onnx; torch {torch.__version__}, onnx {onnx.__version__}")


if __name__ == "__main__":
    main()
