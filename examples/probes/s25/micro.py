"""Micro-timings of guided-xfeat pieces on this host (default scene, shipped ckpt)."""
import os, time, sys
import numpy as np, torch
from pathlib import Path
from pixviz.core.checkpoint import load_checkpoint
from pixviz.data.scene import load_scene
from pixviz.core.inference import predict, prepare_image
import torch.nn.functional as F
scene = load_scene(Path(os.path.expanduser("~/.cache/pixviz/scenes/synth-default-seed0")))
model, meta = load_checkpoint("examples/pixselect_default_cpu.pt")
print(model.conf)
print("threads", torch.get_num_threads())
names = scene.test_names[:10]
def t(f, n=10):
    f(); ts = []
    for _ in range(n):
        t0 = time.perf_counter(); f(); ts.append((time.perf_counter() - t0) * 1e3)
    return round(float(np.median(ts)), 2)
rgb = scene.load_rgb(names[0])
print("load_rgb", t(lambda: scene.load_rgb(names[0])))
print("predict", t(lambda: predict(model, rgb)))
prep = prepare_image(rgb, model.conf)
x = prep.tensor().unsqueeze(0)
g = x.float().mean(1, keepdim=True)
bb = model.backbone
with torch.inference_mode():
    print("trunk full", t(lambda: bb(g, heads=False)))
    small = F.interpolate(g, scale_factor=0.5, mode="bilinear", align_corners=False, antialias=True)
    print("trunk half", t(lambda: bb(small, heads=False)))
    out = bb(g, heads=False)
    print("heat head", t(lambda: model.heat_head(out["feats_B64hw"])))
    print("bb heads", t(lambda: bb.heads(out)))
    hid, feats = model.coord_features(x, backbone_heads=False)
    print("hidden", hid.shape)
from pixviz.core.xfeat import detect
p = predict(model, rgb)
maps = p.backbone_maps
print("detect", t(lambda: detect(maps)))
f = detect(maps)
print("keypoints", len(f.uv_F2))
from pixviz.core.guided import cell_of
cells = cell_of(p, f.uv_F2[:1000])
print("distinct cells of 1000 kps", len(np.unique(cells)))
print("coords_at 1000 kps", t(lambda: p.coords_at(cells)))
