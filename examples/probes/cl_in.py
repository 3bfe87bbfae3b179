import time, torch, numpy as np
from pixviz.core.backbone import XFeatBackbone, _xfeat_trunk
bb = XFeatBackbone()
x = torch.rand(1, 3, 480, 640)
def tm(f, n=30):
    with torch.inference_mode():
        for _ in range(5): f()
        ts=[]
        for _ in range(n):
            t=time.perf_counter(); f(); ts.append(time.perf_counter()-t)
    return 1e3*np.median(ts)
xc = x.contiguous(memory_format=torch.channels_last)
print("cl input", tm(lambda: _xfeat_trunk(bb.net, xc)))
print("nchw input", tm(lambda: _xfeat_trunk(bb.net, x)))
print("conversion", tm(lambda: x.contiguous(memory_format=torch.channels_last)))
h = torch.rand(1, 128, 60, 80); cells = torch.randint(0, 4800, (960,))
from pixviz.core.network import patches_at_cells
print("patches", tm(lambda: patches_at_cells(h, cells, 3)))
def p2(hidden_1Chw, cells_N, patch, dilation=1):
    _, C, h, w = hidden_1Chw.shape
    r = patch // 2
    d = torch.arange(-r, r + 1) * dilation
    rows = ((cells_N // w)[:, None, None] + d[None, :, None]).clamp_(0, h - 1)
    cols = ((cells_N % w)[:, None, None] + d[None, None, :]).clamp_(0, w - 1)
    hwc = hidden_1Chw[0].permute(1, 2, 0)
    return hwc[rows, cols].permute(0, 3, 1, 2).reshape(len(cells_N), C * patch * patch)
assert torch.equal(p2(h, cells, 3), patches_at_cells(h, cells, 3))
print("patches hwc", tm(lambda: p2(h, cells, 3)))
hcl = h.contiguous(memory_format=torch.channels_last)
assert torch.equal(p2(hcl, cells, 3), patches_at_cells(h, cells, 3))
print("patches hwc from cl", tm(lambda: p2(hcl, cells, 3)))
