import time, sys, numpy as np, torch, warnings
warnings.filterwarnings("ignore")
from pixviz.core.backbone import XFeatBackbone, _xfeat_trunk
bb = XFeatBackbone()
class Trunk(torch.nn.Module):
    def __init__(s, n): super().__init__(); s.n = n
    def forward(s, x): return _xfeat_trunk(s.n, x)[1]
tr = Trunk(bb.net).eval()
x = torch.rand(1, 1, 480, 640)
torch.onnx.export(tr, (x,), "/tmp/pv/s25/trunk.onnx", dynamo=False, input_names=["x"], output_names=["f"],
                  dynamic_axes={"x": {2: "H", 3: "W"}, "f": {2: "h", 3: "w"}}, opset_version=17)
sys.path.insert(0, "/tmp/pv/s25/ort")
import onnxruntime as ort
so = ort.SessionOptions(); so.intra_op_num_threads = 2
s = ort.InferenceSession("/tmp/pv/s25/trunk.onnx", so, providers=["CPUExecutionProvider"])
def t(f, n=15):
    for _ in range(3): f()
    ts = []
    for _ in range(n):
        t0 = time.perf_counter(); f(); ts.append((time.perf_counter() - t0) * 1e3)
    return round(float(np.median(ts)), 2)
for H, W in ((480, 640), (256, 320)):
    x = torch.rand(1, 1, H, W)
    xn = x.numpy()
    with torch.inference_mode():
        ref = tr(x.contiguous(memory_format=torch.channels_last))
        print(H, W, "eager", t(lambda: tr(x.contiguous(memory_format=torch.channels_last))), "ort", t(lambda: s.run(None, {"x": xn})))
    print(" diff", float(np.abs(s.run(None, {"x": xn})[0] - ref.numpy()).max()))
