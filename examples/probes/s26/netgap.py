import torch, time, numpy as np, warnings, sys, os, glob, cv2
warnings.filterwarnings("ignore")
from pixviz.core.checkpoint import load_checkpoint
from pixviz.core.inference import predict
model, _ = load_checkpoint("examples/pixselect_default_cpu.pt")
torch.set_num_threads(2)
ims = sorted(glob.glob(os.path.expanduser("~/.cache/pixviz/scenes/synth-default-seed0/**/*.png"), recursive=True))[:10]
rgbs = [cv2.imread(p)[..., ::-1].copy() for p in ims]
for r in rgbs: predict(model, r)
big = np.random.rand(3000, 3000)
def busy(ms):
    t = time.perf_counter()
    while (time.perf_counter() - t) * 1e3 < ms: np.sin(big[:200])
for gap in ("none", "sleep", "busy", "bigmem"):
    ts = []
    for rnd in range(3):
        for r in rgbs:
            if gap == "sleep": time.sleep(0.05)
            elif gap == "busy": busy(50)
            elif gap == "bigmem": big.sum(axis=0); busy(20)
            ts.append(predict(model, r).network_ms)
    print(gap, np.median(ts).round(1), flush=True)
