import time, numpy as np, torch, torch.nn.functional as F, warnings
warnings.filterwarnings("ignore")
from pixviz.core.backbone import XFeatBackbone
bb = XFeatBackbone(); net = bb.net
c = net.block1[0].layer[0]
x = torch.rand(1, 1, 480, 640)
xcl = x.contiguous(memory_format=torch.channels_last)
def t(f, n=30):
    for _ in range(3): f()
    ts = []
    for _ in range(n):
        t0 = time.perf_counter(); f(); ts.append((time.perf_counter() - t0) * 1e3)
    return round(float(np.median(ts)), 3)
with torch.inference_mode():
    ref = c(xcl)
    print("conv CL", t(lambda: c(xcl)), "conv NCHW", t(lambda: c(x)))
    with torch.backends.mkldnn.flags(enabled=False):
        print("no mkldnn NCHW", t(lambda: c(x)), float((c(x) - ref).abs().max()))
    w, b = c.weight, c.bias
    def shifts(x):
        p = F.pad(x, (1, 1, 1, 1))
        out = b.view(1, 4, 1, 1).expand(1, 4, 480, 640).clone()
        for i in range(3):
            for j in range(3):
                out += w[:, 0, i, j].view(1, 4, 1, 1) * p[:, :, i:i + 480, j:j + 640]
        return out
    print("shifts", t(lambda: shifts(x)), float((shifts(x) - ref).abs().max()))
    u = F.unfold(x, 3, padding=1)  # 1, 9, HW
    print("unfold+mm", t(lambda: (w.view(4, 9) @ F.unfold(x, 3, padding=1)[0]).view(1, 4, 480, 640) + b.view(1, 4, 1, 1)))
    n = net.norm
    print("instnorm", t(lambda: n(x)), "manual", t(lambda: (x - x.mean()) / torch.sqrt(x.var(unbiased=False) + n.eps)),
          float(((x - x.mean()) / torch.sqrt(x.var(unbiased=False) + n.eps) - n(x)).abs().max()), n)
    print("mean1", t(lambda: x.mean(dim=1, keepdim=True)))
