import os, numpy as np, torch, warnings
warnings.filterwarnings("ignore")
from pixviz.core.checkpoint import load_checkpoint
from torch.profiler import profile, ProfilerActivity
model, _ = load_checkpoint("examples/pixselect_default_cpu.pt")
bb = model.backbone
g = torch.rand(1, 1, 480, 640)
with torch.inference_mode():
    out = bb(g, heads=False)
    for name, fn in (("heat", lambda: model.heat_head(out["feats_B64hw"])), ("bbheads", lambda: bb.heads(out)),
                     ("trunk", lambda: bb(g, heads=False))):
        fn()
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            fn()
        ev = {e.key: e.count for e in prof.key_averages()}
        print(name, {k: v for k, v in ev.items() if "conv" in k and ("slow" in k or "mkldnn" in k)})
    print(out["gray_B1HW"].shape, out["gray_B1HW"].stride(), bb.net._unfold2d(out["gray_B1HW"], ws=8).stride())
