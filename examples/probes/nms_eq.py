import time, numpy as np, torch, torch.nn.functional as F, cv2
rng = np.random.default_rng(0)
for trial in range(20):
    h = rng.random((480, 640)).astype(np.float32) ** 4
    if trial % 2: h = np.round(h * 20) / 20  # ties
    t = torch.from_numpy(h)
    a = F.max_pool2d(t[None, None], 5, stride=1, padding=2)[0, 0].numpy()
    b = cv2.dilate(h, np.ones((5, 5), np.uint8), borderType=cv2.BORDER_REPLICATE)
    assert np.array_equal(a, b), trial
def tm(f, n=50):
    f(); ts=[]
    for _ in range(n):
        t0=time.perf_counter(); f(); ts.append(time.perf_counter()-t0)
    return 1e3*np.median(ts)
print("maxpool", tm(lambda: F.max_pool2d(t[None, None], 5, stride=1, padding=2)))
print("dilate", tm(lambda: cv2.dilate(h, np.ones((5, 5), np.uint8), borderType=cv2.BORDER_REPLICATE)))
print("sep maxpool", tm(lambda: F.max_pool2d(F.max_pool2d(t[None, None], (1,5), stride=1, padding=(0,2)), (5,1), stride=1, padding=(2,0))))
