import time, numpy as np, torch, warnings
warnings.filterwarnings("ignore")
from pixviz.core.backbone import XFeatBackbone, _xfeat_trunk
bb = XFeatBackbone()
net = bb.net
class Trunk(torch.nn.Module):
    def __init__(s, n): super().__init__(); s.n = n
    def forward(s, x): return _xfeat_trunk(s.n, x)[1]
tr = Trunk(net).eval()
def t(f, x, n=15):
    for _ in range(3): f(x)
    ts = []
    for _ in range(n):
        t0 = time.perf_counter(); f(x); ts.append((time.perf_counter() - t0) * 1e3)
    return round(float(np.median(ts)), 2)
for H, W in ((480, 640), (256, 320)):
    x = torch.rand(1, 1, H, W).contiguous(memory_format=torch.channels_last)
    with torch.inference_mode():
        ref = tr(x)
        print(H, W, "eager CL", t(tr, x), "eager NCHW", t(tr, x.contiguous()))
    with torch.no_grad():
        js = torch.jit.freeze(torch.jit.trace(tr, x).eval())
        jo = torch.jit.optimize_for_inference(torch.jit.trace(tr, x).eval())
        print(" jit.freeze", t(js, x), "optimize_for_inference", t(jo, x), "NCHW oi", t(jo, x.contiguous()))
        print(" max diff", float((jo(x) - ref).abs().max()), float(ref.abs().max()))
