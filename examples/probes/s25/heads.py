import time, numpy as np, torch, warnings
warnings.filterwarnings("ignore")
from pixviz.core.checkpoint import load_checkpoint
model, _ = load_checkpoint("examples/pixselect_default_cpu.pt")
bb = model.backbone
def t(f, n=20):
    for _ in range(3): f()
    ts = []
    for _ in range(n):
        t0 = time.perf_counter(); f(); ts.append((time.perf_counter() - t0) * 1e3)
    return round(float(np.median(ts)), 2)
g = torch.rand(1, 1, 480, 640)
with torch.inference_mode():
    out = bb(g, heads=False)
    f = out["feats_B64hw"]; fc = f.contiguous(memory_format=torch.channels_last)
    print("heat head NCHW", t(lambda: model.heat_head(f)), "CL", t(lambda: model.heat_head(fc)))
    print("reliability head NCHW", t(lambda: bb.net.heatmap_head(f)), "CL", t(lambda: bb.net.heatmap_head(fc)))
    u = bb.net._unfold2d(out["gray_B1HW"], ws=8)
    print("unfold", t(lambda: bb.net._unfold2d(out["gray_B1HW"], ws=8)), u.shape, u.is_contiguous())
    uc = u.contiguous(memory_format=torch.channels_last)
    print("kp head NCHW", t(lambda: bb.net.keypoint_head(u)), "CL", t(lambda: bb.net.keypoint_head(uc)))
    print("normalize", t(lambda: torch.nn.functional.normalize(f, dim=1)))
    print("trunk", t(lambda: bb(g, heads=False)))
    print(bb.net.keypoint_head, bb.net.heatmap_head, model.heat_head)
