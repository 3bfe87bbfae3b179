import os, time, numpy as np, torch, warnings
warnings.filterwarnings("ignore")
from pathlib import Path
from pixviz.core.checkpoint import load_checkpoint
from pixviz.data.scene import load_scene
from pixviz.core.inference import predict
scene = load_scene(Path(os.path.expanduser("~/.cache/pixviz/scenes/synth-default-seed0")))
model, _ = load_checkpoint("examples/pixselect_default_cpu.pt")
rgbs = [scene.load_rgb(n) for n in scene.test_names[:10]]
cells = np.arange(0, 4800, 7)
def run():
    a, b = [], []
    for r in rgbs:
        t0 = time.perf_counter(); p = predict(model, r); p.backbone_maps; t1 = time.perf_counter(); p.coords_at(cells); t2 = time.perf_counter()
        a.append((t1 - t0) * 1e3); b.append((t2 - t1) * 1e3)
    return a, b
res = {False: ([], []), True: ([], [])}
for rep in range(6):
    for fd in (False, True):
        torch.set_flush_denormal(fd)
        a, b = run(); res[fd][0].extend(a); res[fd][1].extend(b)
for fd, (a, b) in res.items():
    print("flush_denormal", fd, "predict", round(np.median(a), 2), "head 686 cells", round(np.median(b), 2))
