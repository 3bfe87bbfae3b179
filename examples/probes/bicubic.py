import time, numpy as np, torch, torch.nn.functional as F
torch.manual_seed(0)
C, h, w = 64, 60, 80
feats = torch.randn(1, C, h, w)
W, H = 640, 480
idx = torch.rand(4096, 2) * torch.tensor([W - 1, H - 1]); idx[:5] = torch.tensor([[0., 0.], [639., 479.], [0., 479.], [3.2, 1.1], [638.7, 2.]])
def ref(feats, idx):
    g = (2.0 * idx / torch.tensor([W - 1, H - 1]) - 1.0).view(1, 1, -1, 2)
    return F.grid_sample(feats, g, mode="bicubic", align_corners=False)[0, :, 0].T
def cubic_w(t):  # PyTorch's upsample cubic coefficients, A = -0.75
    A = -0.75
    def c1(x): return ((A + 2) * x - (A + 3)) * x * x + 1
    def c2(x): return ((A * x - 5 * A) * x + 8 * A) * x - 4 * A
    return torch.stack([c2(t + 1), c1(t), c1(1 - t), c2(2 - t)], -1)
def mine(feats, idx):
    _, C, h, w = feats.shape
    g = 2.0 * idx / torch.tensor([W - 1, H - 1]) - 1.0
    ix = ((g[:, 0] + 1) * w - 1) / 2; iy = ((g[:, 1] + 1) * h - 1) / 2
    x0 = torch.floor(ix); y0 = torch.floor(iy)
    wx = cubic_w(ix - x0); wy = cubic_w(iy - y0)  # (N,4)
    off = torch.arange(-1, 3)
    xs = x0.long()[:, None] + off; ys = y0.long()[:, None] + off  # (N,4)
    wx = wx * ((xs >= 0) & (xs < w)); wy = wy * ((ys >= 0) & (ys < h))
    xs = xs.clamp(0, w - 1); ys = ys.clamp(0, h - 1)
    hwC = feats[0].permute(1, 2, 0)
    taps = hwC[ys[:, :, None], xs[:, None, :]]  # (N,4,4,C)
    return torch.einsum("nijc,ni,nj->nc", taps, wy, wx)
a, b = ref(feats, idx), mine(feats, idx)
print("maxdiff", (a - b).abs().max().item())
def tm(f, n=30):
    f(); ts=[]
    for _ in range(n):
        t=time.perf_counter(); f(); ts.append(time.perf_counter()-t)
    return 1e3*np.median(ts)
with torch.inference_mode():
    print("grid_sample", tm(lambda: ref(feats, idx)))
    print("mine", tm(lambda: mine(feats, idx)))
