import os, numpy as np, torch, warnings
warnings.filterwarnings("ignore")
from pathlib import Path
from pixviz.core.checkpoint import load_checkpoint
from pixviz.data.scene import load_scene
from pixviz.core.inference import predict
scene = load_scene(Path(os.path.expanduser("~/.cache/pixviz/scenes/synth-default-seed0")))
model, _ = load_checkpoint("examples/pixselect_default_cpu.pt")
rgbs = [scene.load_rgb(n) for n in scene.test_names[:10]]
for r in rgbs[:3]:
    p = predict(model, r); p.backbone_maps
from torch.profiler import profile, ProfilerActivity
with profile(activities=[ProfilerActivity.CPU]) as prof:
    for r in rgbs:
        p = predict(model, r); p.backbone_maps
print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=25))
