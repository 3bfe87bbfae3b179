import time, numpy as np, cv2, torch
import torch.nn.functional as F
from numpy.lib.stride_tricks import sliding_window_view
rng = np.random.default_rng(0)
n, s, h = 177, 3, 7
side = 2 * h + 1; ws = side + 2 * s
win = rng.uniform(0, 255, (n, ws, ws)).astype(np.float32)
pat = rng.uniform(0, 255, (n, side, side)).astype(np.float32)
def t(f, k=20):
    f(); ts = []
    for _ in range(k):
        t0 = time.perf_counter(); f(); ts.append((time.perf_counter() - t0) * 1e3)
    return round(float(np.median(ts)), 3)
def loop():
    c = np.empty((n, 2 * s + 1, 2 * s + 1), np.float32)
    for i in range(n):
        c[i] = cv2.matchTemplate(win[i], pat[i], cv2.TM_CCOEFF_NORMED)
    return c
def batched():
    T = pat - pat.mean((1, 2), keepdims=True)
    V = sliding_window_view(win, (side, side), axis=(1, 2))  # n, 7, 7, 15, 15
    num = np.einsum("nijkl,nkl->nij", V, T, optimize=True)
    S = V.sum((3, 4)); S2 = (V * V).sum((3, 4))
    N = side * side
    den = np.sqrt(np.maximum(S2 - S * S / N, 0) * (T * T).sum((1, 2))[:, None, None])
    return num / den
def torchc():
    w = torch.from_numpy(win)[None]  # 1, n, 21, 21
    T = torch.from_numpy(pat); T = T - T.mean((1, 2), keepdim=True)
    num = F.conv2d(w.double(), T[:, None].double(), groups=n)[0]
    ones = torch.ones(n, 1, side, side, dtype=torch.float64)
    S = F.conv2d(w.double(), ones, groups=n)[0]; S2 = F.conv2d(w.double() ** 2, ones, groups=n)[0]
    den = torch.sqrt(((S2 - S * S / (side * side)).clamp(min=0)) * (T.double() ** 2).sum((1, 2))[:, None, None])
    return (num / den).numpy()
def integral():
    T = pat - pat.mean((1, 2), keepdims=True)
    V = sliding_window_view(win, (side, side), axis=(1, 2))
    num = np.einsum("nijkl,nkl->nij", V, T)
    w64 = win.astype(np.float64)
    I = np.zeros((n, ws + 1, ws + 1)); I[:, 1:, 1:] = w64.cumsum(1).cumsum(2)
    I2 = np.zeros((n, ws + 1, ws + 1)); I2[:, 1:, 1:] = (w64 * w64).cumsum(1).cumsum(2)
    box = lambda I: I[:, side:, side:] - I[:, :-side, side:] - I[:, side:, :-side] + I[:, :-side, :-side]
    S, S2 = box(I), box(I2)
    den = np.sqrt(np.maximum(S2 - S * S / (side * side), 0) * (T.astype(np.float64) ** 2).sum((1, 2))[:, None, None])
    return num / den
ref = loop()
for f in (loop, batched, torchc, integral):
    print(f.__name__, t(f), float(np.abs(f() - ref).max()))
