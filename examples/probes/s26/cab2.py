import os, sys, numpy as np, torch, time
from pathlib import Path
from pixviz.data.scene import load_scene
from pixviz.runs.localize_split import open_localizer
scene = load_scene(Path(os.path.expanduser("~/.cache/pixviz/scenes/synth-default-seed0")))
ck = Path("examples/pixselect_default_cpu.pt")
L = {"eager": open_localizer(scene, ck, device="cpu"), "compiled": open_localizer(scene, ck, device="cpu", compile=True)}
names = scene.test_names[:40]
res = {k: [] for k in L}
for i, n in enumerate(names):
    for k in (list(L) if i % 2 else list(L)[::-1]):
        L[k].clear_caches(); res[k].append(L[k].prediction(n).network_ms)
print({k: round(float(np.median(v)), 1) for k, v in res.items()})
