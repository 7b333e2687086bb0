"""Throughput of EfficientNet-Lite0 feature extraction (1280-d pooled output, 224x224 input) in the peers.

The network is `efficientnet-lite-pytorch`'s EfficientNet-Lite0, the model the fixtures of
model/fixtures/make_efficientnet_fixtures.py are made with (TensorFlow's "same" padding, ReLU6, no
squeeze-excitation), with a seeded random init (the same compute as the ImageNet weights) and its `_fc` layer
replaced by the identity, so that it returns the pooled features, as `topomap extract` does.
Prints one line per configuration, in the format of peers.py:

    peer=<name>-efficientnet-lite0 threads=<t> batch=<b> img_per_s=<median>

Usage: python efficientnet_peers.py [--threads 2] [--batch 8] [--seconds 5] [--peers torch,torch_cl,ort]
Needs torch, onnx, onnxruntime and efficientnet-lite-pytorch==0.1.0 (pip install them into a venv).
The extract bench runs it beside peers.py (`--peers`).
"""
import argparse
import os
import statistics
import tempfile
import time

ap = argparse.ArgumentParser()
ap.add_argument("--threads", type=int, default=2)
ap.add_argument("--batch", type=int, default=8)
ap.add_argument("--seconds", type=float, default=5.0)
ap.add_argument("--peers", default="torch,torch_cl,ort")
a = ap.parse_args()


def rate(fn, batch):
    """Images per second: batch / median run time, after 3 warm-up runs, over at least 5 runs and --seconds."""
    for _ in range(3):
        fn()
    times, end = [], time.perf_counter() + a.seconds
    while len(times) < 5 or time.perf_counter() < end:
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return batch / statistics.median(times)


import torch  # noqa: E402
from efficientnet_lite_pytorch import EfficientNet  # noqa: E402

torch.manual_seed(0)
torch.set_num_threads(a.threads)
net = EfficientNet.from_name("efficientnet-lite0").eval()
net._fc = torch.nn.Identity()
x = torch.randn(a.batch, 3, 224, 224)
with torch.inference_mode():
    assert tuple(net(x[:1]).shape) == (1, 1280), "the pooled features"
for peer in a.peers.split(","):
    if peer in ("torch", "torch_cl"):
        m, xi = net, x
        if peer == "torch_cl":
            m, xi = net.to(memory_format=torch.channels_last), x.contiguous(memory_format=torch.channels_last)
        with torch.inference_mode():
            r = rate(lambda: m(xi), a.batch)
    elif peer == "ort":
        import onnxruntime as ort

        with tempfile.TemporaryDirectory() as tmp:
            path = os.path.join(tmp, "efficientnet_lite0_features.onnx")
            torch.onnx.export(net.to(memory_format=torch.contiguous_format), (x[:1],), path, input_names=["x"],
                              output_names=["y"], dynamic_axes={"x": {0: "b"}, "y": {0: "b"}}, opset_version=17,
                              dynamo=False)
            so = ort.SessionOptions()
            so.intra_op_num_threads = a.threads
            so.inter_op_num_threads = 1
            s = ort.InferenceSession(path, so, providers=["CPUExecutionProvider"])
        xn = x.numpy()
        assert s.run(None, {"x": xn})[0].shape == (a.batch, 1280), "the pooled features"
        r = rate(lambda: s.run(None, {"x": xn}), a.batch)
    else:
        raise SystemExit(f"unknown peer {peer}")
    print(f"peer={peer}-efficientnet-lite0 threads={a.threads} batch={a.batch} img_per_s={r:.1f}", flush=True)
