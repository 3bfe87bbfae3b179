import torch, time, numpy as np, warnings, sys
warnings.filterwarnings("ignore")
from pixviz.core.checkpoint import load_checkpoint
from pixviz.core.inference import prepare_image
import cv2, glob, os
model, _ = load_checkpoint("examples/pixselect_default_cpu.pt")
ims = sorted(glob.glob(os.path.expanduser("~/.cache/pixviz/scenes/synth-default-seed0/**/*.png"), recursive=True))[:10]
xs = [prepare_image(cv2.imread(p)[..., ::-1].copy(), model.conf).tensor().unsqueeze(0) for p in ims]
def fwd(x):
    hidden, feats = model.coord_features(x, backbone_heads=False)
    h, w = hidden.shape[-2:]
    return hidden, feats, model.heatmap(feats, h, w)
def t(f, n=2):
    ts = []
    for _ in range(n):
        for x in xs:
            t0 = time.perf_counter(); f(x); ts.append((time.perf_counter() - t0) * 1e3)
    return np.median(ts)
with torch.inference_mode():
    fwd(xs[0]); print("eager", t(fwd), flush=True)
    t0 = time.time(); cf = torch.compile(fwd); cf(xs[0]); print("compile s", round(time.time() - t0, 1), flush=True)
    a, b = fwd(xs[1]), cf(xs[1])
    print("max diff hidden", (a[0] - b[0]).abs().max().item(), "heat", (a[2] - b[2]).abs().max().item())
    for r in range(3): print("eager", t(fwd), "compiled", t(cf), flush=True)
