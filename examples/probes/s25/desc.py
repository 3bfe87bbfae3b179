import os, time, numpy as np, torch
from pathlib import Path
from pixviz.core.checkpoint import load_checkpoint
from pixviz.data.scene import load_scene
from pixviz.core.inference import predict
from pixviz.core.xfeat import detect, descriptors_at
scene = load_scene(Path(os.path.expanduser("~/.cache/pixviz/scenes/synth-default-seed0")))
model, _ = load_checkpoint("examples/pixselect_default_cpu.pt")
p = predict(model, scene.load_rgb(scene.test_names[0])); maps = p.backbone_maps
f = detect(maps)
def t(fn, k=20):
    fn(); ts = []
    for _ in range(k):
        t0 = time.perf_counter(); fn(); ts.append((time.perf_counter() - t0) * 1e3)
    return round(float(np.median(ts)), 2)
print("detect", t(lambda: detect(maps)), "desc 4096", t(lambda: descriptors_at(maps, f.uv_F2)), "desc 700", t(lambda: descriptors_at(maps, f.uv_F2[:700])))
